"""`twin bench --grid DIR`: the offline jobs (campaign, evaluation), timed as the user runs them.

Runs the real commands as subprocesses, one after the other, in DIR:

1. `twin campaign scenarios/library/paper_grid.yaml --out DIR/paper_grid --workers 2`
   (651 runs over 20 demonstrations at 1 kHz) -> `campaign_paper_grid_s`;
2. `twin evaluate DIR/paper_grid --out DIR/evaluation --cluster local:2` (5 folds, one seed,
   the raven-1khz preset at the native 1 kHz) -> `evaluate_paper_grid_s`.

Each command's wall time, CPU time (user + system of the whole process tree) and peak memory
are recorded: `peak_rss_mb` is the largest sum of the resident set sizes of the command and
all its descendants (Dask workers included), sampled every 0.2 s from /proc. (`ru_maxrss`,
what /usr/bin/time reports, is not used: it counts the forked parent's pages before `exec`, so
a large bench process would be reported instead of the command.) The machine's load average
before and after is kept beside them: other processes on a shared machine slow the commands
down. These take minutes, so they are not part of `twin bench --quick`.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from importlib.resources import files
from pathlib import Path
from typing import Any

PAPER_GRID = files("scenarios") / "library" / "paper_grid.yaml"
SAMPLE_S = 0.2  # how often the process tree's memory is sampled


def twin_command(*args: str) -> list[str]:
    """The `twin` console script's command line, in this Python."""
    return [sys.executable, "-m", "twin.cli", *args]


def _tree_rss_kb(root: int) -> int:
    """Sum of VmRSS (kB) of `root` and its descendants (Linux /proc; 0 elsewhere)."""
    parent: dict[int, int] = {}
    rss: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat", "rb") as f:
                ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
            with open(f"/proc/{entry.name}/statm", "rb") as f:
                pages = int(f.read().split()[1])
        except (OSError, ValueError, IndexError):  # gone meanwhile, or not ours to read
            continue
        parent[int(entry.name)], rss[int(entry.name)] = ppid, pages
    keep, frontier = {root}, [root]
    children: dict[int, list[int]] = {}
    for pid, ppid in parent.items():
        children.setdefault(ppid, []).append(pid)
    while frontier:
        for child in children.get(frontier.pop(), []):
            if child not in keep:
                keep.add(child)
                frontier.append(child)
    page_kb = os.sysconf("SC_PAGE_SIZE") // 1024
    return sum(rss.get(pid, 0) for pid in keep) * page_kb


def _stop(proc: subprocess.Popen) -> None:
    """End a timed command as a user's stop would: SIGTERM (the command closes its workers and
    files, tested in tests/test_shutdown.py), then SIGKILL if it is still there after 5 s."""
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def timed_run(cmd: list[str], log: Path, env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run `cmd` (output to `log`); its wall and CPU seconds, peak tree RSS and exit code."""
    load0 = os.getloadavg()[0]
    peak = [0]
    t0 = time.perf_counter()
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        done = threading.Event()

        def sample() -> None:
            while not done.wait(SAMPLE_S):
                peak[0] = max(peak[0], _tree_rss_kb(proc.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)  # this child's own resource usage
        except BaseException:  # Ctrl-C or SIGTERM (twin.cli.shutdown): stop the command too
            done.set()
            _stop(proc)
            raise
        proc.returncode = rc = os.waitstatus_to_exitcode(status)
        done.set()
        sampler.join()
    wall = time.perf_counter() - t0
    cpu = usage.ru_utime + usage.ru_stime
    return {
        "command": " ".join(cmd),
        "returncode": rc,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "peak_rss_mb": round(peak[0] / 1024, 1),
        "load_before": round(load0, 2),
        "load_after": round(os.getloadavg()[0], 2),
        "log": str(log),
    }


def run_grid(
    folder: str | Path,
    workers: int = 2,
    campaign: str | Path | None = None,
    evaluate_args: tuple[str, ...] = (),
    progress: bool = True,
) -> dict[str, Any]:
    """Time the paper-grid campaign (skipped when `campaign` names one already written) and
    its evaluation in `folder`; the figures `twin bench --json` reports."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out: dict[str, Any] = {"grid": {}}
    data = Path(campaign) if campaign else folder / "paper_grid"
    if campaign is None:
        cmd = twin_command("campaign", str(PAPER_GRID), "--out", str(data), "--workers",
                           str(workers), "--quiet", "--overwrite")  # fmt: skip
        _say(progress, f"bench grid: {' '.join(cmd[2:])}")
        run = out["grid"]["campaign"] = timed_run(cmd, folder / "campaign.log", env)
        _check(run, "campaign")
        out["campaign_paper_grid_s"] = run["wall_s"]
    cmd = twin_command("evaluate", str(data), "--out", str(folder / "evaluation"), "--quiet",
                       "--cluster", f"local:{workers}", *evaluate_args)  # fmt: skip
    _say(progress, f"bench grid: {' '.join(cmd[2:])}")
    run = out["grid"]["evaluate"] = timed_run(cmd, folder / "evaluate.log", env)
    _check(run, "evaluate")
    out["evaluate_paper_grid_s"] = run["wall_s"]
    out["peak_rss_mb"] = max(r["peak_rss_mb"] for r in out["grid"].values())
    out["grid"]["cpus"] = os.cpu_count()
    return out


def _check(run: dict[str, Any], what: str) -> None:
    if run["returncode"] != 0:
        raise RuntimeError(f"bench grid: {what} exited {run['returncode']} (see {run['log']})")


def _say(enabled: bool, text: str) -> None:
    if enabled:
        print(text, flush=True)


def format_grid(result: dict[str, Any]) -> str:
    """The grid figures as a few lines for the bench's summary."""
    lines = ["offline jobs (paper grid, 1 kHz):"]
    for key, what in (("campaign", "twin campaign, 651 runs"), ("evaluate", "twin evaluate")):
        run = result.get("grid", {}).get(key)
        if run:
            lines.append(
                f"  {what}: {run['wall_s']:.0f} s wall, {run['cpu_s']:.0f} s CPU, peak "
                f"{run['peak_rss_mb']:.0f} MB (process tree), load {run['load_before']:.1f} -> "
                f"{run['load_after']:.1f}"
            )
    return "\n".join(lines)
