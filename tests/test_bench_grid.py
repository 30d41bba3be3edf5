"""twin/cli/bench_grid.py: the offline jobs' timing measures real subprocesses (their wall
and CPU time, the memory of the whole process tree); `--grid` is refused with `--quick`."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

from twin.cli import main
from twin.cli.bench_grid import timed_run

# a child that holds ~80 MB and starts a grandchild holding ~120 MB at the same time
_TREE = """
import subprocess, sys, time
a = bytearray(80 * 2**20)
code = "import time; b = bytearray(120 * 2**20); time.sleep(1.2)"
subprocess.run([sys.executable, "-c", code], check=True)
"""


def test_timed_run_reports_the_memory_of_the_whole_process_tree(tmp_path):
    run = timed_run([sys.executable, "-c", _TREE], tmp_path / "tree.log")
    assert run["returncode"] == 0
    assert run["wall_s"] >= 1.2
    assert run["peak_rss_mb"] >= 190  # both at once: more than either process alone
    assert run["peak_rss_mb"] < 400  # and not the test process's own memory
    assert run["cpu_s"] >= 0.0 and run["log"].endswith("tree.log")


def test_timed_run_keeps_the_exit_code_and_the_output(tmp_path):
    run = timed_run([sys.executable, "-c", "print('hello'); raise SystemExit(3)"], tmp_path / "x")
    assert run["returncode"] == 3
    assert (tmp_path / "x").read_text().strip() == "hello"


def test_grid_is_refused_with_quick(tmp_path, capsys):
    assert main(["bench", "--quick", "--grid", str(tmp_path)]) == 2
    assert "--grid" in capsys.readouterr().err


def test_an_interrupted_timed_run_stops_its_command(tmp_path):
    pid_file = tmp_path / "pid"
    child = f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(60)"

    def interrupt() -> None:  # Ctrl-C once the command is running
        while not pid_file.exists() or not pid_file.read_text():
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt, daemon=True).start()
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        timed_run([sys.executable, "-c", child], tmp_path / "x")
    assert time.monotonic() - t0 < 20
    with pytest.raises(ProcessLookupError):  # gone and reaped, not left running
        os.kill(int(pid_file.read_text()), 0)
