"""Fuzzing the log reader: mutated MCAP logs through `read_log` and `twin info`, outcomes counted.

Inputs are real logs the project writes (write_trajectory with labels, faults, tool poses and
/tf; a LogWriter log with small chunks, alarms, contexts and log lines; lz4 and uncompressed
variants). Each case applies one seeded mutation (truncation, bit flips, a zeroed range, a
duplicated range, a huge number written over 8 bytes) and reads the result in-process:

    ok        read cleanly (a truncated file with its LogWarning counts here)
    error     a clean user error: LogError from read_log, exit 2 from `twin info`
    crash     anything else (an exception escaping, another exit status): a bug
    memory    peak traced allocation over 2x that of reading the unmutated input (+1 MiB)
    slow      over 20x the unmutated input's read time (and over 0.5 s)

A read over either bound is read once more and keeps its better figures (`judged`): the
traced peak and the clock count every thread, so only a bound the input itself crosses
repeats.

    .venv/bin/python benchmarks/fuzz.py [--cases 10000] [--seed 0] [--json out.json]
    .venv/bin/python benchmarks/fuzz.py --parser scenario|campaign|jigsaws|model|rosbag ...

Exit status 1 when any case crashed or broke the memory/time bounds (the first few are
printed with their seed and mutation, so that each can be replayed alone with --only).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
import tracemalloc
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import robots
from twin.cli import main as cli_main  # the CLI package or module, whichever this tree has
from twin.logs import LogError, LogWarning, LogWriter, read_log, write_trajectory
from twin.types import ArmJoints, Trajectory

MUTATIONS = ("truncate", "bitflip", "zero", "duplicate", "huge")
_HUGE = (2**31, 2**32 - 1, 2**40, 2**63, 2**64 - 1)  # written over 8 bytes (little-endian)


def sample_trajectory(n: int = 120, seed: int = 0) -> Trajectory:
    """A two-arm Raven trajectory with gestures, an error and a fault (like `inject` writes)."""
    rng = np.random.default_rng(seed)
    arms = {}
    for arm, name in (("left", "raven2_left"), ("right", "raven2_right")):
        r = robots.load(name)
        arms[arm] = ArmJoints(
            name, r.lower + (r.upper - r.lower) * rng.random((n, r.nq)), rng.random(n)
        )
    gesture = np.array(["G1"] * (n // 2) + ["G11"] * (n - n // 2))
    fault = np.array([""] * (n // 3) + ["f1"] * (n // 3) + [""] * (n - 2 * (n // 3)))
    erroneous = fault != ""
    onset = np.where(erroneous, n // 3 * 1e-3, np.nan)
    meta = {
        "robot": "raven2",
        "rate_hz": 1000,
        "scenario": {"faults": [{"id": "f1", "target": "joint_offset:shoulder", "arm": "left"}]},
    }
    t = np.arange(n) * 1e-3
    return Trajectory(t, arms, gesture, erroneous, fault, onset, meta)


def write_inputs(folder: Path) -> list[Path]:
    """The unmutated logs (written fresh: deterministic bytes for one seed)."""
    traj = sample_trajectory()
    paths = [
        write_trajectory(folder / "zstd.mcap", traj),
        write_trajectory(folder / "lz4.mcap", traj, compression="lz4"),
        write_trajectory(folder / "none.mcap", traj, compression="none"),
    ]
    events = folder / "events.mcap"
    with LogWriter(events, {"rate_hz": 1000}, labels=["gesture"], chunk_size=2048) as w:
        for i in range(120):
            t = i * 1e-3
            q = {a: j.q[i] for a, j in traj.arms.items()}
            jaw = {a: float(j.jaw[i]) for a, j in traj.arms.items()}
            w.joint_states(t, q, jaw, traj.robots())
            if i % 40 == 0:
                w.gesture(t, "G1" if i < 60 else "G11")
                w.context(t, "G1", {"G1": 0.8, "G11": 0.2})
                w.alarm(t, {"start": t, "gesture": "G1", "source": "envelope", "event": "start"})
                w.log(t, "warning", f"alarm start at {t}")
                w.tool_pose(t, "left", np.eye(4))
    paths.append(events)
    return paths


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    """One mutation of `kind` at seeded random places."""
    n = len(data)
    if kind == "truncate":
        return data[: int(rng.integers(0, n))]
    b = bytearray(data)
    if kind == "bitflip":
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == "zero":
        i = int(rng.integers(0, n))
        j = min(n, i + int(rng.integers(1, 257)))
        b[i:j] = bytes(j - i)
    elif kind == "duplicate":
        i = int(rng.integers(0, n))
        j = min(n, i + int(rng.integers(1, 4097)))
        k = int(rng.integers(0, n))
        b[k:k] = data[i:j]
    elif kind == "huge":
        i = int(rng.integers(0, max(1, n - 8)))
        big = _HUGE[int(rng.integers(0, len(_HUGE)))]
        b[i : i + 8] = big.to_bytes(8, "little")
    return bytes(b)


def run_read_log(path: Path) -> str:
    try:
        read_log(path)
    except LogError:
        return "error"
    return "ok"


def run_info(path: Path) -> str:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = cli_main(["info", str(path)])
    return {0: "ok", 2: "error"}.get(rc, f"exit {rc}")


RUNNERS: dict[str, Callable[[Path], str]] = {"read_log": run_read_log, "info": run_info}


@dataclass
class Baseline:
    peak: int
    seconds: float


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def _reset_rss_peak() -> int:
    """Reset the kernel's peak-RSS mark (Linux clear_refs 5); the RSS now, in bytes (0: no
    /proc, then RSS growth is not measured)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return 0
    return _status_kb("VmRSS") * 1024


def measure(fn: Callable[[Path], str], path: Path) -> tuple[str, int, float, str, int]:
    """(outcome, peak traced bytes, seconds, detail, peak RSS growth in bytes) of one read.

    The traced peak (tracemalloc) sees Python's allocations; the RSS growth (the kernel's
    peak-RSS mark minus the RSS before) sees C ones too (sqlite, zstd, numpy buffers)."""
    rss0 = _reset_rss_peak()
    tracemalloc.start()
    t0 = time.perf_counter()
    detail = ""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LogWarning)
            out = fn(path)
    except Exception as exc:  # noqa: BLE001 (a crash is what we are counting)
        out, detail = "crash", f"{type(exc).__name__}: {exc}"[:300]
    except SystemExit as exc:
        out, detail = "crash", f"SystemExit {exc.code}"
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = max(0, _status_kb("VmHWM") * 1024 - rss0) if rss0 else 0
    if out.startswith("exit"):
        out, detail = "crash", out
    return out, peak, seconds, detail, rss


def judged(
    fn: Callable[[Path], str], path: Path, base: Baseline, timed: bool
) -> tuple[str, int, float, str, int]:
    """`measure` one read and class it against the unmutated input's `base`: "memory" over
    2x its traced peak + 1 MiB, "slow" (when `timed`) over max(0.5 s, 20x its time).

    A read over a bound is measured once more and keeps its better figures: tracemalloc and
    the clock count every thread of the process (in a test run, servers that earlier tests
    left behind), so a bound crossed by the input itself repeats and a stray one does not."""

    def bound(peak: int, seconds: float) -> tuple[str, str] | None:
        if peak > 2 * base.peak + 2**20:
            return "memory", f"peak {peak} B vs {base.peak} B unmutated"
        if timed and seconds > max(0.5, 20 * base.seconds):
            return "slow", f"{seconds:.2f} s vs {base.seconds:.3f} s unmutated"
        return None

    out, peak, seconds, detail, rss = measure(fn, path)
    if out == "crash" or bound(peak, seconds) is None:
        return out, peak, seconds, detail, rss
    _, peak2, seconds2, _, rss2 = measure(fn, path)
    peak, seconds, rss = min(peak, peak2), min(seconds, seconds2), min(rss, rss2)
    out, detail = bound(peak, seconds) or (out, detail)
    return out, peak, seconds, detail, rss


def fuzz(
    cases: int, seed: int, runners: list[str], only: int | None = None, timed: bool = True
) -> dict:
    """Run `cases` mutated reads per runner; return the counts and the first failures
    (`timed=False`: no time bound, for the default tests on a loaded machine)."""
    rng = np.random.default_rng(seed)
    counts: dict[str, Counter] = {r: Counter() for r in runners}
    by_mutation: dict[str, Counter] = {m: Counter() for m in MUTATIONS}
    failures: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        inputs = write_inputs(folder)
        blobs = [p.read_bytes() for p in inputs]
        warm = folder / "warm.mcap"  # the CLI imports its error classes on the first error:
        warm.write_bytes(b"not a log")  # make that happen before anything is measured
        for r in runners:
            RUNNERS[r](warm)
        base = {
            (r, i): Baseline(*measure(RUNNERS[r], p)[1:3])
            for r in runners
            for i, p in enumerate(inputs)
        }
        case_path = folder / "case.mcap"
        for case in range(cases):
            kind = MUTATIONS[case % len(MUTATIONS)]
            src = int(rng.integers(0, len(inputs)))
            case_rng = np.random.default_rng([seed, case])
            if only is not None and case != only:
                continue
            case_path.write_bytes(mutate(blobs[src], kind, case_rng))
            for r in runners:
                out, _, _, detail, _ = judged(RUNNERS[r], case_path, base[(r, src)], timed)
                counts[r][out] += 1
                by_mutation[kind][out] += 1
                if out in ("crash", "memory", "slow") and len(failures) < 20:
                    failures.append(
                        {
                            "case": case,
                            "runner": r,
                            "input": inputs[src].name,
                            "mutation": kind,
                            "outcome": out,
                            "detail": detail,
                        }
                    )
    return {
        "cases": cases,
        "seed": seed,
        "counts": {r: dict(c) for r, c in counts.items()},
        "by_mutation": {m: dict(c) for m, c in by_mutation.items()},
        "failures": failures,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000, help="mutated files")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runner", choices=[*RUNNERS, "all"], default="all")
    ap.add_argument("--only", type=int, default=None, help="run this one case (replay)")
    ap.add_argument("--json", metavar="PATH", help="write the counts as JSON")
    ap.add_argument(
        "--parser",
        default="mcap",
        help="mcap (logs, this file), or scenario, campaign, jigsaws, model, rosbag "
        "(benchmarks/fuzz_inputs.py)",
    )
    args = ap.parse_args(argv)
    if args.parser != "mcap":
        return _main_inputs(args)
    runners = list(RUNNERS) if args.runner == "all" else [args.runner]
    t0 = time.perf_counter()
    res = fuzz(args.cases, args.seed, runners, args.only)
    res["seconds"] = round(time.perf_counter() - t0, 1)
    for r, c in res["counts"].items():
        print(f"{r:9s} " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    for m, c in res["by_mutation"].items():
        print(f"  {m:10s} " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    for f in res["failures"][:10]:
        print(
            f"FAIL case {f['case']} ({f['runner']}, {f['input']}, {f['mutation']}): "
            f"{f['outcome']}: {f['detail']}"
        )
    print(f"{args.cases} cases in {res['seconds']} s (seed {args.seed})")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 1 if res["failures"] else 0


def _main_inputs(args: argparse.Namespace) -> int:
    """--parser other than mcap: benchmarks/fuzz_inputs.py's harness, printed alike."""
    sys.path.insert(0, str(Path(__file__).parent))
    import fuzz_inputs

    res = fuzz_inputs.fuzz_parser(args.parser, args.cases, args.seed)
    print(f"{args.parser:9s} " + ", ".join(f"{k} {v}" for k, v in sorted(res["counts"].items())))
    for m, c in res["by_mutation"].items():
        print(f"  {m:10s} " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    for f in res["failures"][:10]:
        print(f"FAIL case {f['case']} ({f['input']}/{f['file']}, {f['mutation']}): "
              f"{f['outcome']}: {f['detail']}")  # fmt: skip
    _print_peaks(res["peaks"])
    print(f"{args.cases} cases in {res['seconds']} s (seed {args.seed})")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 1 if res["failures"] else 0


def _print_peaks(peaks: dict) -> None:
    mib = 2**20
    for name, p in peaks["unmutated"].items():
        print(f"  unmutated {name}: traced {p['traced'] / mib:.2f} MiB, "
              f"RSS growth {p['rss_growth'] / mib:.2f} MiB")  # fmt: skip
    for key, p in peaks["max"].items():
        print(f"  largest {key}: {p['bytes'] / mib:.2f} MiB (case {p['case']})")
    print(f"  process peak RSS: {peaks['max_rss'] / mib:.1f} MiB")


if __name__ == "__main__":
    sys.exit(main())
