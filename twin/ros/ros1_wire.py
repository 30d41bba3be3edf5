"""ROS 1 on the wire without a ROS install: the master's and the nodes' XML-RPC APIs and TCPROS
topic connections, on the standard library (xmlrpc, socket, threading). docs/live.md.

A ROS 1 node registers its topics with the master (`ROS_MASTER_URI`, XML-RPC) and serves a
small XML-RPC API of its own (`requestTopic`, `publisherUpdate`, ...). A subscriber asks each
publisher's node for a TCPROS port, connects, and both sides exchange a connection header
(callerid, topic, type, md5sum, message_definition); then every message is a 4-byte
little-endian length and the serialised message (ROS 1 serialisation: rosbags' typestore,
`twin.ros.messages`). This module knows nothing of message contents:

- `Node`: the node's XML-RPC server, master calls, and the lists of its topics.
- `Subscription`: connections to every publisher of one topic; `Node.poll` (the caller's
  thread, one selector over every connection) appends what `recv` returns to the
  subscription's inbox (no per-message work: the consumer splits and decodes frames in
  bulk, `twin.ros.ros1_decode`).
- `Publication`: a TCPROS server socket; `publish(raw)` sends one frame to every subscriber.

Everything binds and advertises 127.0.0.1 unless ROS_IP or ROS_HOSTNAME say otherwise.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import struct
import threading
import time
import xmlrpc.client
from collections import deque
from xmlrpc.server import SimpleXMLRPCRequestHandler, SimpleXMLRPCServer

from robots.errors import InputError

DEFAULT_MASTER = "http://127.0.0.1:11311"
RECV_BYTES = 1 << 18
CONNECT_TIMEOUT_S = 2.0


class Ros1Error(InputError):
    """No reachable ROS master, or a master that refuses the node (one clear message)."""


def master_uri(spec: str = "ros1") -> str:
    """`ros1` -> ROS_MASTER_URI or http://127.0.0.1:11311; `ros1:http://host:port` (or the
    URI alone) as given."""
    uri = spec if spec.startswith("http") else spec.partition(":")[2]
    uri = uri or os.environ.get("ROS_MASTER_URI") or DEFAULT_MASTER
    if not uri.startswith("http://"):
        raise Ros1Error(f"--source {spec}: the master URI must be http://HOST:PORT, got {uri!r}")
    return uri


def own_host() -> str:
    """The address this node binds and advertises: ROS_IP, else ROS_HOSTNAME, else loopback."""
    return os.environ.get("ROS_IP") or os.environ.get("ROS_HOSTNAME") or "127.0.0.1"


def encode_header(fields: dict[str, str]) -> bytes:
    """A TCPROS connection header: per field a length-prefixed `key=value`, all prefixed."""
    body = b"".join(
        struct.pack("<I", len(b)) + b for b in (f"{k}={v}".encode() for k, v in fields.items())
    )
    return struct.pack("<I", len(body)) + body


def decode_header(body: bytes) -> dict[str, str]:
    out, p = {}, 0
    while p + 4 <= len(body):
        (n,) = struct.unpack_from("<I", body, p)
        key, _, value = body[p + 4 : p + 4 + n].decode(errors="replace").partition("=")
        out[key] = value
        p += 4 + n
    return out


def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed")
        buf += chunk
    return bytes(buf)


def read_header(sock: socket.socket) -> dict[str, str]:
    (n,) = struct.unpack("<I", _read_exact(sock, 4))
    if n > 1 << 20:
        raise ConnectionError(f"connection header of {n} bytes")
    return decode_header(_read_exact(sock, n))


class _QuietHandler(SimpleXMLRPCRequestHandler):
    def log_message(self, *args) -> None:  # no access log on the terminal
        pass


class Node:
    """One ROS 1 node: its XML-RPC slave API and its master registrations."""

    def __init__(self, name: str, master: str) -> None:
        self.name = name if name.startswith("/") else "/" + name
        self.master_uri = master
        self.host = own_host()
        self._master = xmlrpc.client.ServerProxy(master, allow_none=True)
        self.subscriptions: dict[str, Subscription] = {}
        self.selector = selectors.DefaultSelector()  # every subscribed connection
        self._drained = 0.0  # perf s when `poll` last read everything
        self._closed = False
        self.publications: dict[str, Publication] = {}
        self._check_master()
        self._server = SimpleXMLRPCServer(
            (self.host, 0), _QuietHandler, allow_none=True, logRequests=False
        )
        self._server.register_instance(_SlaveApi(self))
        self.uri = f"http://{self.host}:{self._server.server_address[1]}/"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def _check_master(self) -> None:
        old = socket.getdefaulttimeout()
        socket.setdefaulttimeout(CONNECT_TIMEOUT_S)
        try:
            self._master.getUri(self.name)
        except (OSError, xmlrpc.client.Error) as exc:
            why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
            raise Ros1Error(
                f"no ROS master at {self.master_uri} ({why}): start roscore there or set "
                "ROS_MASTER_URI / --source ros1:http://HOST:PORT"
            ) from None
        finally:
            socket.setdefaulttimeout(old)

    def call_master(self, method: str, *args):
        code, msg, value = getattr(self._master, method)(self.name, *args)
        if code != 1:
            raise Ros1Error(f"ROS master {self.master_uri}: {method} refused ({msg})")
        return value

    def subscribe(self, topic: str, msgtype: str, md5sum: str = "*", start=True) -> Subscription:
        """A subscription of `topic`; registered with the master (and connected to the
        publishers it names) now, or by `register` later."""
        sub = Subscription(self, topic, msgtype, md5sum)
        self.subscriptions[topic] = sub
        if start:
            self.register(sub)
        return sub

    def register(self, sub: Subscription) -> None:
        sub.update(self.call_master("registerSubscriber", sub.topic, sub.msgtype, self.uri))

    def advertise(self, topic: str, msgtype: str, md5sum: str, definition: str) -> Publication:
        pub = Publication(self, topic, msgtype, md5sum, definition)
        self.publications[topic] = pub
        self.call_master("registerPublisher", topic, msgtype, self.uri)
        return pub

    def poll(self, timeout_s: float) -> None:
        """Read what every subscribed connection has received, waiting up to timeout_s for
        something (in the caller's thread: no reader threads, no per-message thread hand-off).

        A chunk's receive time is the wake-up that saw it; a chunk already waiting when the
        call began (the caller was busy) gets the end of the previous poll: it arrived since."""
        if self._closed:
            return
        t0 = time.perf_counter()
        events = self.selector.select(timeout_s)
        now = time.perf_counter()
        recv = now if now - t0 > 50e-6 or not self._drained else self._drained
        for key, _ in events:
            sub, cid, uri = key.data
            try:
                data = key.fileobj.recv(RECV_BYTES)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:
                sub.ended(cid, uri, key.fileobj)
                continue
            sub.inbox.append((cid, data, recv))
            sub.last_arrival = now
        self._drained = time.perf_counter()

    def close(self) -> None:
        """Unregister everything from the master (it is left as it was) and close sockets."""
        for topic in list(self.subscriptions):
            with contextlib.suppress(OSError, xmlrpc.client.Error):
                self._master.unregisterSubscriber(self.name, topic, self.uri)
            self.subscriptions.pop(topic).close()
        for topic in list(self.publications):
            with contextlib.suppress(OSError, xmlrpc.client.Error):
                self._master.unregisterPublisher(self.name, topic, self.uri)
            self.publications.pop(topic).close()
        self._server.shutdown()
        self._server.server_close()
        self._closed = True
        self.selector.close()


class _SlaveApi:
    """The node API the master and other nodes call (ROS 1 Slave API)."""

    def __init__(self, node: Node) -> None:
        self.node = node

    def getMasterUri(self, _caller):  # noqa: N802 - ROS's method names
        return 1, "", self.node.master_uri

    def getPid(self, _caller):  # noqa: N802
        return 1, "", os.getpid()

    def shutdown(self, _caller, msg=""):
        return 1, "", 0  # another node took our name: we keep running, the master moved on

    def getSubscriptions(self, _caller):  # noqa: N802
        return 1, "", [[t, s.msgtype] for t, s in self.node.subscriptions.items()]

    def getPublications(self, _caller):  # noqa: N802
        return 1, "", [[t, p.msgtype] for t, p in self.node.publications.items()]

    def getBusStats(self, _caller):  # noqa: N802
        return 1, "", [[], [], []]

    def getBusInfo(self, _caller):  # noqa: N802
        return 1, "", []

    def paramUpdate(self, _caller, _key, _value):  # noqa: N802
        return 1, "", 0

    def publisherUpdate(self, _caller, topic, publishers):  # noqa: N802
        sub = self.node.subscriptions.get(topic)
        if sub is not None:
            threading.Thread(target=sub.update, args=(publishers,), daemon=True).start()
        return 1, "", 0

    def requestTopic(self, _caller, topic, protocols):  # noqa: N802
        pub = self.node.publications.get(topic)
        if pub is None:
            return -1, f"not a publisher of {topic}", []
        if not any(p and p[0] == "TCPROS" for p in protocols):
            return 0, "TCPROS only", []
        return 1, "", ["TCPROS", self.node.host, pub.port]


class Subscription:
    """TCPROS connections to every publisher of one topic, bytes into one inbox."""

    def __init__(self, node: Node, topic: str, msgtype: str, md5sum: str) -> None:
        self.node, self.topic, self.msgtype, self.md5sum = node, topic, msgtype, md5sum
        self.inbox: deque[tuple[int, bytes, float]] = deque()  # (connection, bytes, perf s)
        self.headers: dict[int, dict[str, str]] = {}  # connection id -> publisher's header
        self.errors: dict[str, str] = {}  # publisher URI -> why it could not be read
        self.last_arrival = 0.0
        self._uris: dict[str, socket.socket] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._next_id = 0

    @property
    def connected(self) -> int:
        return len(self.headers)

    def update(self, publishers: list[str]) -> None:
        """Connect to the publishers not connected yet (the master's list, or an update)."""
        for uri in publishers:
            with self._lock:
                if uri in self._uris or self._closed:
                    continue
                self._uris[uri] = None
            try:
                self._connect(uri)
            except (OSError, ConnectionError, xmlrpc.client.Error, ValueError) as exc:
                self.errors[uri] = str(exc) or type(exc).__name__
                with self._lock:
                    self._uris.pop(uri, None)

    def _connect(self, uri: str) -> None:
        proxy = xmlrpc.client.ServerProxy(uri)
        code, msg, proto = proxy.requestTopic(self.node.name, self.topic, [["TCPROS"]])
        if code != 1 or not proto or proto[0] != "TCPROS":
            raise ConnectionError(f"{uri} refused {self.topic}: {msg}")
        sock = socket.create_connection((proto[1], int(proto[2])), timeout=CONNECT_TIMEOUT_S)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        fields = {
            "callerid": self.node.name,
            "topic": self.topic,
            "type": self.msgtype,
            "md5sum": self.md5sum,
            "tcp_nodelay": "1",
        }
        sock.sendall(encode_header(fields))
        header = read_header(sock)
        if "error" in header:
            sock.close()
            raise ConnectionError(f"{uri}: {header['error']}")
        sock.settimeout(None)
        with self._lock:
            cid = self._next_id
            self._next_id += 1
            self._uris[uri] = sock
            self.headers[cid] = header
        sock.setblocking(False)
        self.node.selector.register(sock, selectors.EVENT_READ, (self, cid, uri))

    def ended(self, cid: int, uri: str, sock: socket.socket) -> None:
        """A publisher's connection closed (its partial frame is lost with it)."""
        with self._lock:
            self._uris.pop(uri, None)
        with contextlib.suppress(KeyError, ValueError):
            self.node.selector.unregister(sock)
        sock.close()
        self.inbox.append((cid, b"", time.perf_counter()))

    def close(self) -> None:
        with self._lock:
            self._closed = True
            socks = [s for s in self._uris.values() if s is not None]
        for s in socks:
            with contextlib.suppress(KeyError, ValueError):
                self.node.selector.unregister(s)
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()


class Publication:
    """A TCPROS server for one topic: subscribers connect, `publish` sends to all of them."""

    def __init__(self, node: Node, topic: str, msgtype: str, md5sum: str, definition: str):
        self.node, self.topic, self.msgtype, self.md5sum = node, topic, msgtype, md5sum
        self.definition = definition
        self._server = socket.create_server((node.host, 0))
        self.port = self._server.getsockname()[1]
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self.sent = 0
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def subscribers(self) -> int:
        return len(self._conns)

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._server.accept()
            except OSError:
                return
            threading.Thread(target=self._handshake, args=(sock,), daemon=True).start()

    def _handshake(self, sock: socket.socket) -> None:
        try:
            sock.settimeout(CONNECT_TIMEOUT_S)
            header = read_header(sock)
            md5 = header.get("md5sum", "")
            if md5 not in ("*", self.md5sum):
                why = (
                    f"{self.topic} is {self.msgtype}/{self.md5sum}, not {header.get('type')}/{md5}"
                )
                sock.sendall(encode_header({"error": why}))
                sock.close()
                return
            reply = {
                "callerid": self.node.name,
                "md5sum": self.md5sum,
                "type": self.msgtype,
                "message_definition": self.definition,
                "latching": "0",
                "topic": self.topic,
            }
            sock.sendall(encode_header(reply))
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, ConnectionError):
            sock.close()
            return
        with self._lock:
            self._conns.append(sock)

    def publish(self, raw: bytes) -> None:
        """One message to every connected subscriber (a broken connection is dropped)."""
        frame = struct.pack("<I", len(raw)) + raw
        with self._lock:
            conns = list(self._conns)
        for sock in conns:
            try:
                sock.sendall(frame)
            except OSError:
                with self._lock:
                    if sock in self._conns:
                        self._conns.remove(sock)
                sock.close()
        self.sent += 1

    def close(self) -> None:
        self._server.close()
        with self._lock:
            conns, self._conns = self._conns, []
        for s in conns:
            s.close()
