"""`make bench-check`: a quick `twin bench` against the targets of docs/performance.md,
printing every figure that misses its target (a developer's check before they stop, not a
CI test: timings on a shared machine are noisy, so a miss says "measure again, idle").

    .venv/bin/python benchmarks/bench_check.py                 # runs twin bench --quick
    .venv/bin/python benchmarks/bench_check.py --json B.json   # checks a bench JSON instead
    .venv/bin/python benchmarks/bench_check.py -- --models M   # extra twin bench arguments

The targets are the table under "## Targets" in docs/performance.md: one row per figure, its
place in the bench JSON in backticks (`monitor_step_us.p99`) and its bound (`<= 50`). Exit
code 0 when every figure the run measured meets its target, 1 when one misses, 2 when the
bench or the page cannot be read.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "performance.md"
ROW = re.compile(r"^\|[^|]*\|\s*`([A-Za-z0-9_.]+)`\s*\|\s*(<=|>=)\s*([0-9.,]+)[^|]*\|", re.M)


class CheckError(Exception):
    """The page has no targets table, or a bench JSON cannot be read."""


@dataclass(frozen=True)
class Target:
    key: str  # dotted path into the bench JSON
    op: str  # "<=" or ">="
    bound: float

    def value(self, result: dict):
        v = result
        for k in self.key.split("."):
            if not isinstance(v, dict) or k not in v:
                return None
            v = v[k]
        return v

    def met(self, value: float) -> bool:
        return value <= self.bound if self.op == "<=" else value >= self.bound


def targets(page: Path = PAGE) -> list[Target]:
    """The rows of the page's "## Targets" table."""
    text = page.read_text()
    m = re.search(r"^## Targets$(.*?)(?=^## |\Z)", text, re.M | re.S)
    if not m:
        raise CheckError(f"{page}: no '## Targets' section")
    rows = [Target(k, op, float(b.replace(",", ""))) for k, op, b in ROW.findall(m.group(1))]
    if not rows:
        raise CheckError(f"{page}: the Targets section has no `key` | <= / >= bound rows")
    return rows


def check(result: dict, rows: list[Target]) -> tuple[list[str], int]:
    """One line per target (measured, bound, met or MISSED by how much) and the misses."""
    lines, missed = [], 0
    for t in rows:
        v = t.value(result)
        if not isinstance(v, (int, float)):
            lines.append(f"  {t.key:<34} not measured by this run")
            continue
        if t.met(v):
            lines.append(f"  {t.key:<34} {v:>10,.1f}  {t.op} {t.bound:g}: met")
            continue
        missed += 1
        by = v / t.bound if t.op == "<=" else t.bound / max(v, 1e-12)
        lines.append(f"  {t.key:<34} {v:>10,.1f}  {t.op} {t.bound:g}: MISSED ({by:.2f}x off)")
    return lines, missed


def run_bench(extra: list[str]) -> dict:
    """`twin bench --quick` (plus `extra`) in this interpreter's environment; its JSON."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.json"
        cmd = [sys.executable, "-m", "twin.cli", "bench", "--quick", "--json", str(out), *extra]
        print("bench-check: " + " ".join(cmd[2:]), flush=True)
        if subprocess.run(cmd, check=False).returncode != 0 or not out.exists():
            raise CheckError("twin bench failed (its output is above)")
        return json.loads(out.read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="check this bench JSON instead of running the bench")
    ap.add_argument("--page", default=str(PAGE), help="the page with the targets")
    ap.add_argument("extra", nargs="*", help="arguments for twin bench (after --)")
    args = ap.parse_args(argv)
    try:
        rows = targets(Path(args.page))
        result = json.loads(Path(args.json).read_text()) if args.json else run_bench(args.extra)
    except (OSError, ValueError, CheckError) as e:
        print(f"bench-check: {e}", file=sys.stderr)
        return 2
    lines, missed = check(result, rows)
    load = (result.get("machine_start") or {}).get("load_avg_1_5_15")
    print(f"bench-check against {args.page} (load at the start {load}):")
    print("\n".join(lines))
    print(f"bench-check: {missed} of {len(rows)} targets missed" if missed else "bench-check: met")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
