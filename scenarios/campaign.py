"""Fault-injection campaigns: a grid of scenarios run over a set of fault-free demonstrations.

A campaign file (YAML, format in docs/scenarios.md) names the demonstrations (a folder of MCAP
logs, or a simulate spec) and a grid: blocks whose scenarios are the product of fault slots,
each slot a list of alternative faults. Every run injects one scenario into one demonstration,
labels the consequences and writes one MCAP log; `campaign.json` lists per run the scenario,
the demonstration, what was drawn, the errors and their times, and the summary tables have
the shape of the published one. Runs are independent (each has its own generator seeded by
the campaign seed and the run index), so the results do not depend on the worker count.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import multiprocessing as mp
import os
import shutil
import signal
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.campaign_summary import summary_markdown, totals  # noqa: F401 - re-exported
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import (
    Scenario,
    ScenarioError,
    _Checker,
    load_scenario,
    parse_fault,
    read_yaml,
)
from twin.cluster import Cluster, TaskFailures, map_tasks
from twin.jsonio import dumps
from twin.progress import progress as show_progress
from twin.types import Trajectory


@dataclass(frozen=True)
class DemoSource:
    """Where the fault-free demonstrations come from: "simulate" or "folder" of MCAP logs."""

    kind: str
    robot: str = "raven2"
    subjects: int = 2
    demos: int = 20
    seed: int = 0
    rate_hz: float = 1000.0
    duration_s: float | None = None
    folder: str = ""


@dataclass(frozen=True)
class Block:
    name: str
    scenarios: tuple[Scenario, ...]
    columns: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Campaign:
    id: str
    description: str
    seed: int
    demos: DemoSource
    blocks: tuple[Block, ...]
    runs: int | None = None
    source: str = "<campaign>"


@dataclass(frozen=True)
class Run:
    index: int
    block: int
    scenario: Scenario
    demo: int


# ---------------------------------------------------------------- loading


def _demo_source(c: _Checker, v: Any, base: Path) -> DemoSource:
    if not isinstance(v, dict) or len(v) != 1 or next(iter(v)) not in ("simulate", "folder"):
        c.fail("demos", "a mapping with one key: simulate or folder", v)
    if "folder" in v:
        folder = c.string(v["folder"], "demos.folder")
        return DemoSource("folder", folder=str((base / folder).resolve()))
    spec = c.mapping(
        v["simulate"],
        "demos.simulate",
        (),
        ("robot", "subjects", "demos", "seed", "rate_hz", "duration_s"),
    )
    robot = c.string(spec.get("robot", "raven2"), "demos.simulate.robot", ("raven2", "dvrk"))
    ints = {}
    for key, default, lo in (("subjects", 2, 1), ("demos", 20, 1), ("seed", 0, 0)):
        x = spec.get(key, default)
        if isinstance(x, bool) or not isinstance(x, int) or x < lo:
            c.fail(f"demos.simulate.{key}", f"an integer >= {lo}", x)
        ints[key] = x
    rate = c.positive(spec.get("rate_hz", 1000.0), "demos.simulate.rate_hz")
    dur = spec.get("duration_s")
    duration = None if dur is None else c.positive(dur, "demos.simulate.duration_s")
    return DemoSource("simulate", robot, rate_hz=rate, duration_s=duration, **ints)


def _block(c: _Checker, v: Any, path: str, base: Path) -> Block:
    c.mapping(v, path, ("name",), ("columns", "product", "scenarios"))
    name = c.string(v["name"], f"{path}.name")
    columns = v.get("columns", {})
    if not isinstance(columns, dict) or not all(isinstance(x, str) for x in columns.values()):
        c.fail(f"{path}.columns", "a mapping of column name to text", columns)
    if ("product" in v) == ("scenarios" in v):
        c.fail(path, "exactly one of product (fault slots) or scenarios (files)", show_got=False)
    if "scenarios" in v:
        files = v["scenarios"]
        if not isinstance(files, list) or not files:
            c.fail(f"{path}.scenarios", "a non-empty list of scenario files", files)
        return Block(name, tuple(load_scenario(base / f) for f in files), dict(columns))
    slots = v["product"]
    if not isinstance(slots, list) or not slots:
        c.fail(f"{path}.product", "a non-empty list of fault slots", slots)
    parsed = []
    for i, slot in enumerate(slots):
        if not isinstance(slot, list) or not slot:
            c.fail(f"{path}.product[{i}]", "a non-empty list of alternative faults", slot)
        alts = []
        for k, alt in enumerate(slot):
            where = f"{path}.product[{i}][{k}]"
            if not isinstance(alt, dict) or "id" not in alt:
                c.fail(
                    f"{where}.id",
                    "an id on every alternative (it names the scenario)",
                    show_got=False,
                )
            alts.append(parse_fault(alt, c.source, where, i))
        parsed.append(alts)
    scenarios = tuple(
        Scenario("+".join(f.id for f in combo), name, tuple(combo), c.source)
        for combo in itertools.product(*parsed)
    )
    return Block(name, scenarios, dict(columns))


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file (errors name the file and the key path)."""
    path = Path(path)
    data = read_yaml(path)
    c = _Checker(str(path))
    c.mapping(data, "", ("id", "demos", "grid"), ("description", "seed", "runs", "anchors"))
    cid = c.string(data["id"], "id")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        c.fail("seed", "an integer >= 0", seed)
    demos = _demo_source(c, data["demos"], path.parent)
    grid = data["grid"]
    if not isinstance(grid, list):  # [] = the fault-free demonstrations only
        c.fail("grid", "a list of blocks ([] for fault-free demonstrations only)", grid)
    blocks = tuple(_block(c, b, f"grid[{i}]", path.parent) for i, b in enumerate(grid))
    runs = data.get("runs")
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int) or runs < 1):
        c.fail("runs", "a positive integer", runs)
    if runs is not None and not blocks:
        c.fail("runs", "no runs with an empty grid (it writes the demonstrations only)", runs)
    return Campaign(cid, str(data.get("description", "")), seed, demos, blocks, runs, str(path))


# ---------------------------------------------------------------- planning


def plan_runs(campaign: Campaign, n_demos: int) -> list[Run]:
    """Every scenario on every demonstration, or (with `runs`) a balanced subset: run k takes
    scenario k mod S on demonstration (scenario + k // S) mod D, so each scenario meets
    distinct demonstrations and every demonstration is used about equally often."""
    cells = [(b, s) for b, blk in enumerate(campaign.blocks) for s in blk.scenarios]
    total = len(cells) * n_demos
    count = total if campaign.runs is None else campaign.runs
    if count > total:
        raise ScenarioError(
            f"{campaign.source}: runs: expected at most {total} "
            f"({len(cells)} scenarios x {n_demos} demonstrations), got {count}"
        )
    if campaign.runs is None:
        return [
            Run(k, b, s, d)
            for k, ((b, s), d) in enumerate(itertools.product(cells, range(n_demos)))
        ]
    n = len(cells)
    return [
        Run(k, cells[k % n][0], cells[k % n][1], (k % n + k // n) % n_demos) for k in range(count)
    ]


# ---------------------------------------------------------------- demonstrations


def demo_specs(src: DemoSource) -> list[tuple]:
    if src.kind == "folder":
        files = sorted(Path(src.folder).glob("*.mcap"))
        if not files:
            raise ScenarioError(f"demos.folder: no *.mcap logs in {src.folder}")
        return [("folder", str(f)) for f in files]
    from scenarios.block_transfer import demo_plan

    return [("simulate", src, s, t) for s, t in demo_plan(src.subjects, src.demos)]


def make_demo(spec: tuple) -> Trajectory:
    if spec[0] == "folder":
        from twin.logs import read_log

        return read_log(spec[1]).require_trajectory()
    from scenarios.block_transfer import demo_rng, simulate_demo

    _, src, subject, trial = spec
    rng = demo_rng(src.seed, subject, trial)
    extra = {} if src.duration_s is None else {"duration_s": src.duration_s}
    return simulate_demo(src.robot, subject, trial, rng, src.rate_hz, seed=src.seed, **extra)


def demo_name(traj: Trajectory, index: int) -> str:
    m = traj.meta
    if "subject" in m and "trial" in m:
        return f"{m['subject']}_T{int(m['trial']):02d}"
    return f"demo{index:02d}"


# ---------------------------------------------------------------- running

MANIFEST = "runs/manifest.jsonl"  # one line per complete run: key, log size, its record
_STATE: dict[str, Any] = {}  # set before the worker pool forks: the _Job


@dataclass(frozen=True)
class _Job:
    """What every run needs: sent once (forked, or scattered to a cluster's workers)."""

    campaign: Campaign
    runs: tuple[Run, ...]
    demos: tuple[Trajectory, ...]
    out: str | None  # where logs go; None: no files
    workers_write: bool = True  # False: a cluster task returns the log's bytes instead


def _compute(job: _Job, k: int) -> tuple[dict[str, Any], Trajectory]:
    """Run k: its own generator (campaign seed, run index), so any worker gives the same."""
    campaign, run = job.campaign, job.runs[k]
    demo = job.demos[run.demo]
    rng = np.random.default_rng([campaign.seed, run.index])
    faulty = label(inject(demo, run.scenario, rng))
    record = {
        "run": run.index,
        "block": campaign.blocks[run.block].name,
        "scenario": run.scenario.id,
        "demo": demo_name(demo, run.demo),
        "faults": faulty.meta["scenario"]["faults"],
        "errors": faulty.meta["errors"],
        "error_types": sorted({e["type"] for e in faulty.meta["errors"]}),
        "error_times": [e["time"] for e in faulty.meta["errors"]],
        "thresholds": faulty.meta["consequence"],
        "fault_notes": faulty.meta["fault_notes"],
    }
    if job.out is not None:
        record["log"] = _log_name(run.index)
    return record, faulty


def _log_name(index: int) -> str:
    return f"runs/{index:04d}.mcap"


def _run_one(k: int) -> dict[str, Any]:
    """A forked pool worker's run: it writes its own log."""
    job: _Job = _STATE["job"]
    record, faulty = _compute(job, k)
    if job.out is not None:
        _write_atomic(Path(job.out) / record["log"], faulty)
    return record


def run_task(k: int, job: _Job) -> tuple[dict[str, Any], bytes | None]:
    """A cluster task: run k, its log written to the shared output folder (bytes None) or
    returned as bytes for the client to write (an output folder the workers do not see)."""
    record, faulty = _compute(job, k)
    if job.out is None:
        return record, None
    if job.workers_write:
        _write_atomic(Path(job.out) / record["log"], faulty)
        return record, None
    import tempfile

    from twin.logs import write_trajectory

    with tempfile.TemporaryDirectory(prefix="twin-run-") as tmp:
        path = Path(tmp) / Path(record["log"]).name
        write_trajectory(path, faulty)
        return record, path.read_bytes()


def _write_atomic(path: Path, traj: Trajectory) -> None:
    """Write a log under out/.partial, then rename it into place: a log under runs/ or demos/
    is always whole (an interrupted write leaves only .partial, which no reader globs)."""
    from twin.logs import write_trajectory

    tmp = path.parent.parent / ".partial" / uuid.uuid4().hex
    tmp.mkdir(parents=True)
    try:
        write_trajectory(tmp / path.name, traj)
        os.replace(tmp / path.name, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    tmp = path.parent.parent / ".partial" / f"{uuid.uuid4().hex}-{path.name}"
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _write_demos(demos: list[Trajectory], folder: Path) -> None:
    """The fault-free source demonstrations, labelled (no errors), beside the runs: a
    monitor trains on both."""
    folder.mkdir(parents=True, exist_ok=True)
    for i, demo in enumerate(demos):
        _write_atomic(folder / f"{demo_name(demo, i)}.mcap", label(demo))


def _worker_signals() -> None:
    """A worker leaves Ctrl-C to the parent (whose `with Pool` ends the pool) and dies at
    once on the SIGTERM of `Pool.terminate` (not through a handler inherited by the fork)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _pool_map(func, items: list, workers: int, desc: str, progress: bool):
    bar = dict(
        desc=desc, unit="run" if desc == "campaign" else "demo", total=len(items), enabled=progress
    )
    if workers <= 1:
        yield from (func(x) for x in show_progress(items, **bar))
        return
    with mp.get_context("fork").Pool(workers, initializer=_worker_signals) as pool:
        yield from show_progress(pool.imap(func, items, chunksize=1), **bar)


# ---------------------------------------------------------------- resume


def run_key(campaign: Campaign, run: Run, demo: str) -> str:
    """What makes a run's log the same log: campaign id and seed, demonstrations, run index,
    scenario (its faults in full) and demonstration; a manifest line of another key is stale."""
    text = json.dumps(
        [
            campaign.id,
            campaign.seed,
            campaign.demos.__dict__,
            run.index,
            run.scenario.id,
            repr(run.scenario.faults),
            demo,
        ],
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _readable_mcap(path: Path, size: int) -> bool:
    """The log is present, of the recorded size, and its MCAP summary reads."""
    try:
        if path.stat().st_size != size:
            return False
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:  # missing, truncated or damaged: not complete, run it again
        return False


def complete_runs(out: str | Path, keys: dict[int, str]) -> dict[int, dict[str, Any]]:
    """Runs already complete in `out`: recorded in the manifest under the same key, their log
    present and readable. `keys` maps run index to run_key. Returns index -> record."""
    path = Path(out) / MANIFEST
    done: dict[int, dict[str, Any]] = {}
    if not path.is_file():
        return done
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
            k, log, size = int(entry["run"]), entry["record"]["log"], int(entry["bytes"])
        except (ValueError, KeyError, TypeError):
            continue  # a line cut short by an interrupted append
        if keys.get(k) == entry.get("key") and _readable_mcap(Path(out) / log, size):
            done[k] = entry["record"]
    return done


class _Manifest:
    """Appends one line per complete run (after its log is in place), flushed at once."""

    def __init__(self, out: str | Path, keys: dict[int, str]) -> None:
        self.out, self.keys = Path(out), keys
        path = self.out / MANIFEST
        torn = path.is_file() and path.stat().st_size and not path.read_bytes().endswith(b"\n")
        self.file = open(path, "a")  # noqa: SIM115 - closed by close()
        if torn:  # an append cut short: end its line, so the next one stays whole
            self.file.write("\n")

    def add(self, record: dict[str, Any]) -> None:
        k = record["run"]
        size = (self.out / record["log"]).stat().st_size
        line = {"run": k, "key": self.keys[k], "bytes": size, "record": record}
        self.file.write(json.dumps(line) + "\n")
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()


# ---------------------------------------------------------------- campaign


def _demo_task(item: tuple[int, tuple, str | None]) -> Trajectory:
    """A pool worker's demonstration: made, and its labelled log written when `folder` is set
    (the writing is most of a demonstration's cost: in the workers, not after them)."""
    index, spec, folder = item
    demo = make_demo(spec)
    if folder is not None:
        _write_atomic(Path(folder) / f"{demo_name(demo, index)}.mcap", label(demo))
    return demo


def _make_demos(
    specs: list[tuple], workers: int, cluster: Cluster | None, progress: bool,
    folder: Path | None = None,
) -> list[Trajectory]:  # fmt: skip
    """The demonstrations; without a cluster their logs are written to `folder` as they are
    made (with a cluster, by the caller)."""
    if cluster is None:
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        items = [(i, spec, None if folder is None else str(folder)) for i, spec in enumerate(specs)]
        return list(_pool_map(_demo_task, items, workers, "demonstrations", progress))
    mapped = map_tasks(
        make_demo, specs, cluster=cluster, progress=progress, desc="demonstrations", unit="demo"
    )
    return mapped.values("demonstrations")


def _run_all(job: _Job, todo: list[int], workers: int, cluster, progress, manifest) -> list:
    """The runs not yet complete: forked pool (no cluster) or cluster tasks."""
    if not todo:
        return []
    if cluster is None:
        _STATE["job"] = job
        try:
            records = []
            for record in _pool_map(_run_one, todo, workers, "campaign", progress):
                if manifest is not None:
                    manifest.add(record)
                records.append(record)
            return records
        finally:
            _STATE.clear()

    def on_result(k: int, value: tuple[dict[str, Any], bytes | None]) -> None:
        record, data = value
        if data is not None:
            _write_bytes_atomic(Path(job.out) / record["log"], data)
        if manifest is not None:
            manifest.add(record)

    mapped = map_tasks(
        run_task, todo, keys=todo, cluster=cluster, shared={"job": job}, progress=progress,
        desc="campaign", unit="run", on_result=on_result,
    )  # fmt: skip
    if mapped.failures:
        raise TaskFailures(mapped.failures, "runs", label="run")
    return [record for record, _ in mapped.results.values()]


def run_campaign(
    campaign: Campaign,
    out: str | Path | None,
    workers: int = 1,
    progress: bool = True,
    cluster: Cluster | None = None,
) -> dict[str, Any]:
    """Run every planned run; write demos/<demo>.mcap (fault-free sources), runs/NNNN.mcap
    and campaign.json under `out` (None: no files). Returns the campaign.json content.

    With `cluster` (twin.cluster.open_cluster) the demonstrations and the runs are its tasks;
    the logs are byte for byte those of the local run. Runs already complete in `out` (see
    complete_runs) are kept, not run again. Runs that fail twice raise TaskFailures after the
    others are written and recorded: running again with the same `out` does only those.
    """
    specs = demo_specs(campaign.demos)
    demo_folder = None if out is None or cluster is not None else Path(out) / "demos"
    demos = _make_demos(specs, workers, cluster, progress, demo_folder)
    runs = plan_runs(campaign, len(demos))
    names = [demo_name(d, i) for i, d in enumerate(demos)]
    keys = {r.index: run_key(campaign, r, names[r.demo]) for r in runs}
    done: dict[int, dict[str, Any]] = {}
    manifest = None
    if out is not None:
        (Path(out) / "runs").mkdir(parents=True, exist_ok=True)
        if demo_folder is None:  # (a cluster's demonstrations: written here)
            _write_demos(demos, Path(out) / "demos")
        done = complete_runs(out, keys)
        manifest = _Manifest(out, keys)
    shared_out = out is not None and (cluster is None or cluster.sees_folder(out))
    job = _Job(
        campaign, tuple(runs), tuple(demos), None if out is None else str(Path(out).resolve()),
        workers_write=shared_out,
    )  # fmt: skip
    todo = [r.index for r in runs if r.index not in done]
    try:
        for record in _run_all(job, todo, workers, cluster, progress, manifest):
            done[record["run"]] = record
    finally:
        if manifest is not None:
            manifest.close()
        if out is not None:
            shutil.rmtree(Path(out) / ".partial", ignore_errors=True)
    records = [done[r.index] for r in runs]
    result = {
        "campaign": campaign.id,
        "description": campaign.description,
        "source": campaign.source,
        "seed": campaign.seed,
        "demos": names,
        "demo_source": campaign.demos.__dict__,
        "blocks": [
            {"name": b.name, "columns": b.columns, "scenarios": len(b.scenarios)}
            for b in campaign.blocks
        ],
        "totals": totals(records),
        "runs": records,
    }
    if out is not None:
        _write_text_atomic(Path(out, "campaign.json"), dumps(result) + "\n")
        _write_text_atomic(Path(out, "summary.md"), summary_markdown(result))
    return result


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}")
    tmp.write_text(text)
    os.replace(tmp, path)
