"""SIGINT and SIGTERM end `twin replay --view`, `twin view`, `twin campaign` and `twin
evaluate` promptly: every child process gone, every port closed, files written so far
complete and readable. A real process tree: `python -m twin.cli` in a session of its own
(the signal goes to the command's process only, as a service manager or `docker stop` sends
it), its children and listening ports read with psutil, the ports probed with sockets."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from twin.logs import read_log

ROOT = Path(__file__).resolve().parents[1]
STOP_S = 2.0  # the promise: ended within 2 s of the signal
SLACK_S = 1.0  # allowance on a loaded 2-core test machine (the measured time is printed)


def _default_sigint() -> None:
    """A background job starts with SIGINT ignored (and Python keeps it so): undo that, as a
    terminal's foreground command has it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Command:
    """`twin ARGS` as a child process; its stdout lines collected by a thread."""

    def __init__(self, args: list[str]) -> None:
        env = os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "twin.cli", *args],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            preexec_fn=_default_sigint,
        )
        self.lines: list[str] = []
        self.errors: list[str] = []
        threading.Thread(
            target=self._read, args=(self.proc.stdout, self.lines), daemon=True
        ).start()
        threading.Thread(
            target=self._read, args=(self.proc.stderr, self.errors), daemon=True
        ).start()

    @staticmethod
    def _read(stream, into: list[str]) -> None:
        for line in stream:
            into.append(line)

    def wait_for(self, pred, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            assert self.proc.poll() is None, f"ended early: {''.join(self.errors)}"
            assert time.monotonic() < deadline, f"not ready: {''.join(self.lines)}"
            time.sleep(0.05)

    def printed(self, text: str) -> bool:
        return any(text in line for line in self.lines + self.errors)

    def tree(self) -> tuple[list[psutil.Process], set[int]]:
        """The children (recursive) and every port the tree listens on."""
        me = psutil.Process(self.proc.pid)
        kids = me.children(recursive=True)
        ports = set()
        for p in [me, *kids]:
            try:
                conns = p.net_connections(kind="inet")
            except psutil.NoSuchProcess:
                continue
            ports |= {c.laddr.port for c in conns if c.status == psutil.CONN_LISTEN}
        return kids, ports

    def stop(self, sig: int) -> tuple[float, list[psutil.Process], set[int]]:
        """Send `sig`; (seconds until the command exited, its children, its ports)."""
        kids, ports = self.tree()
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=STOP_S + SLACK_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        return time.monotonic() - t0, kids, ports


def _assert_clean(elapsed, kids, ports, rc: int, codes=(130, 143)) -> None:
    print(f"ended {elapsed:.2f} s after the signal, rc {rc}, {len(kids)} children, {ports}")
    assert elapsed < STOP_S + SLACK_S
    assert rc in codes, rc
    gone, alive = psutil.wait_procs(kids, timeout=0.5)
    assert not alive, f"children left running: {alive}"
    for port in ports:
        with socket.socket() as s:
            s.settimeout(0.5)
            assert s.connect_ex(("127.0.0.1", port)) != 0, f"port {port} still open"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_replay_with_view_stops_cleanly(sim_logs, tmp_path, sig):
    out = tmp_path / "replay.mcap"
    cmd = Command(["replay", str(sim_logs["faulty"]), "--view", "--port", "0", "--out", str(out)])
    cmd.wait_for(lambda: cmd.printed("view:"))
    cmd.wait_for(lambda: len(cmd.tree()[1]) >= 3)  # dashboard + meshcat web + zmq
    partial = out.with_name(out.name + ".partial")
    cmd.wait_for(lambda: partial.exists() and partial.stat().st_size > 100_000)  # frames in
    elapsed, kids, ports = cmd.stop(sig)
    assert kids and len(ports) >= 3
    _assert_clean(elapsed, kids, ports, cmd.proc.returncode)
    log = read_log(out)  # complete, under its final name
    assert 10 < log.topics["/robot/joint_states"] < len(sim_logs["traj"])


def test_view_stops_cleanly_on_sigterm(sim_logs):
    cmd = Command(["view", str(sim_logs["faulty"]), "--port", "0"])
    cmd.wait_for(lambda: cmd.printed("view:"))
    cmd.wait_for(lambda: len(cmd.tree()[1]) >= 3)
    elapsed, kids, ports = cmd.stop(signal.SIGTERM)
    _assert_clean(elapsed, kids, ports, cmd.proc.returncode, (0, 143))  # "Ctrl-C to stop": 0


CAMPAIGN = """
id: stop
seed: 5
demos:
  simulate: {robot: raven2, subjects: 2, demos: 6, seed: 1, rate_hz: 200, duration_s: 20}
grid:
  - name: grasper
    columns: {grasper target: either}
    product:
      - - {id: drop, target: grasper_angle, arm: transfer, window: {start: 0.55, end: 0.70},
           value: {ramp: [1.3, 1.4], theta: 0.001}}
        - {id: stuck, target: grasper_angle, arm: transfer, window: {start: 0.65, end: 0.90},
           value: {ramp: [0.3, 0.4], theta: 0.001}}
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_campaign_with_workers_stops_cleanly(tmp_path, sig):
    spec = tmp_path / "c.yaml"
    spec.write_text(CAMPAIGN)
    out = tmp_path / "camp"
    cmd = Command(["campaign", str(spec), "--out", str(out), "--workers", "2"])
    cmd.wait_for(lambda: len(cmd.tree()[0]) >= 2)  # the worker pool is up
    time.sleep(1.5)
    elapsed, kids, ports = cmd.stop(sig)
    _assert_clean(elapsed, kids, ports, cmd.proc.returncode)
    for path in out.rglob("*.mcap"):  # whatever was written is whole
        if ".partial" not in path.parts:
            read_log(path)


def test_evaluate_stops_cleanly_on_sigterm(sim_logs, tmp_path):
    out = tmp_path / "report"
    cmd = Command(["evaluate", str(sim_logs["dir"]), "--folds", "2", "--size", "tiny",
                   "--out", str(out)])  # fmt: skip
    cmd.wait_for(lambda: cmd.printed("folds (seed"))  # training began
    time.sleep(0.5)
    elapsed, kids, ports = cmd.stop(signal.SIGTERM)
    _assert_clean(elapsed, kids, ports, cmd.proc.returncode)
    time.sleep(0.2)
    assert cmd.printed("interrupted") and not (out / "results.json").exists()
