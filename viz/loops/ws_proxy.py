"""A thin loopback relay so that every Foxglove client can connect to `twin replay --foxglove`.

foxglove-sdk's WebSocket server accepts only the subprotocol `foxglove.sdk.v1` (it has no
option for more); Foxglove's published client library `@foxglove/ws-protocol`, Lichtblick and
Foxglove Studio releases before the SDK ask for `foxglove.websocket.v1`, the same protocol
under its earlier name, and get HTTP 400. The relay listens on the public port, renames the
subprotocol in the opening handshake (request: websocket.v1 -> sdk.v1; answer: back), and
then copies bytes both ways unchanged: the frames are the same protocol's.
"""

from __future__ import annotations

import contextlib
import re
import socket
import threading

OLD, NEW = b"foxglove.websocket.v1", b"foxglove.sdk.v1"
_PROTOCOL = re.compile(rb"(?im)^(sec-websocket-protocol:[^\r\n]*)")
MAX_HEAD = 64 * 1024


def _head(sock: socket.socket) -> tuple[bytes, bytes]:
    """An HTTP head (through the blank line) and whatever came after it."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk or len(data) > MAX_HEAD:
            raise ConnectionError("no complete HTTP head")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _rename(head: bytes, a: bytes, b: bytes) -> bytes:
    return _PROTOCOL.sub(lambda m: m.group(1).replace(a, b), head)


def _pump(src: socket.socket, dst: socket.socket) -> None:
    with contextlib.suppress(OSError):
        while data := src.recv(65536):
            dst.sendall(data)
    for s in (src, dst):
        with contextlib.suppress(OSError):
            s.shutdown(socket.SHUT_RDWR)


class SubprotocolRelay:
    """Listens on host:port (0: any free port) and relays to 127.0.0.1:upstream."""

    def __init__(self, host: str, port: int, upstream: int) -> None:
        self.upstream = upstream
        self.sock = socket.create_server((host, port))
        self.port = self.sock.getsockname()[1]
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, name="ws-relay", daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.sock.accept()
            except OSError:  # closed
                return
            threading.Thread(target=self._serve, args=(client,), daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        up = None
        try:
            head, rest = _head(client)
            protocols = _PROTOCOL.search(head)
            old = bool(protocols) and OLD in protocols.group(1) and NEW not in protocols.group(1)
            up = socket.create_connection(("127.0.0.1", self.upstream))
            with self._lock:
                self._open |= {client, up}
            up.sendall((_rename(head, OLD, NEW) if old else head) + rest)
            answer, rest = _head(up)
            client.sendall((_rename(answer, NEW, OLD) if old else answer) + rest)
        except (OSError, ConnectionError):
            for s in (client, up):
                if s is not None:
                    s.close()
            return
        threading.Thread(target=_pump, args=(up, client), daemon=True).start()
        _pump(client, up)

    def close(self) -> None:
        """Stop listening and cut every relayed connection."""
        self.sock.close()
        with self._lock:
            for s in self._open:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                s.close()
            self._open.clear()
