"""Fuzzing the other parsers: scenario YAML, campaign YAML, JIGSAWS folders, model folders and
ROS bags (benchmarks/fuzz.py runs this with `--parser`; MCAP logs stay there).

Each parser has real inputs built here (the scenario and campaign library files; a small
JIGSAWS task folder; a tiny trained model folder; dVRK bags in ROS 1, ROS 2 sqlite3 and
ROS 2 mcap written with rosbags as tests/test_rosbag.py does). A case copies one input, and
for a folder picks one of its files, applies one seeded mutation — fuzz.py's byte mutations,
plus `retype` for text (a YAML/CSV value replaced by another type or a huge number) — and
parses it in-process. Outcomes are counted as fuzz.py counts them: ok, error (the parser's
InputError: the CLI prints it as one line and exits 2), crash (anything else), memory, slow.
"""

from __future__ import annotations

import gzip
import importlib.util
import resource
import shutil
import sys
import tempfile
import time
import warnings
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from robots.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ROOT / "scenarios" / "library"
TEXT_MUTATIONS = ("retype",)
_VALUES = (
    "[]",
    "{}",
    "null",
    "-1",
    "1e308",
    "nan",
    "'x'",
    "[1, [2, {a: 3}]]",
    "99999999999999999999",
)


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


fuzz = sys.modules.get("fuzz") or _load("fuzz", Path(__file__).with_name("fuzz.py"))


# ---------------------------------------------------------------- inputs


def scenario_inputs(folder: Path) -> list[Path]:
    campaigns = {"demo_campaign", "fault_free", "generalisation", "paper_grid", "subtle"}
    return [p for p in sorted(LIBRARY.glob("*.yaml")) if p.stem not in campaigns]


def campaign_inputs(folder: Path) -> list[Path]:
    names = ("demo_campaign", "fault_free", "generalisation", "subtle")
    return [LIBRARY / f"{n}.yaml" for n in names]


def jigsaws_inputs(folder: Path) -> list[Path]:
    """A small Knot_Tying folder: 3 trials (one gzipped), transcriptions, meta, error labels."""
    task = "Knot_Tying"
    root = folder / task
    kin = root / "kinematics" / "AllGestures"
    tr = root / "transcriptions"
    kin.mkdir(parents=True)
    tr.mkdir()
    rng = np.random.default_rng(0)
    for i, code in enumerate(("B001", "C001", "D001")):
        text = "".join(
            " ".join(f"{v:.6f}" for v in row) + "\n" for row in rng.normal(size=(30, 76))
        )
        path = kin / f"{task}_{code}.txt"
        if i == 1:
            with gzip.open(f"{path}.gz", "wt") as f:
                f.write(text)
        else:
            path.write_text(text)
        (tr / f"{task}_{code}.txt").write_text("1 12 G1 \n13 30 G12 \n")
    (root / f"meta_file_{task}.txt").write_text(
        f"{task}_B001\t\tN\t8\t\t1\t1\t1\t2\t1\t2\n{task}_C001\t\tI\t14\t\t2\t2\t2\t3\t2\t3\n"
    )
    labels = root / "error_labels"
    labels.mkdir()
    (labels / "error_KT_G1.csv").write_text(
        f"name,label_err1_nor0\n{task}_B001_1_12.avi,1\n{task}_C001_1_12.avi,0\n"
    )
    return [root]


def model_inputs(folder: Path) -> list[Path]:
    """A tiny model folder (classifier, prior, detectors, envelope) on short 100 Hz demos."""
    from monitors.learn.model_folder import save_bundle
    from monitors.learn.recording import from_trajectory
    from monitors.learn.train import TrainConfig, train
    from scenarios.block_transfer import demo_rng, simulate_demo
    from scenarios.consequence import label
    from scenarios.faults import inject
    from scenarios.schema import load_scenario

    scn = load_scenario(LIBRARY / "grasper_g5.yaml")
    trajs = []
    for k, s in enumerate((1, 2, 3)):
        d = simulate_demo("raven2", s, 1, demo_rng(0, s, 1), 100.0, duration_s=10.0, seed=0)
        trajs += [label(d), label(inject(d, scn, np.random.default_rng(k)))]
    recs = [from_trajectory(t, f"r{i}") for i, t in enumerate(trajs)]
    cfg = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False)
    save_bundle(train(recs[:4], recs[4:], cfg), folder / "models")
    return [folder / "models"]


def rosbag_inputs(folder: Path) -> list[Path]:
    bags = _load("test_rosbag", ROOT / "tests" / "test_rosbag.py")
    out = []
    for kind in ("ros1", "sqlite3", "mcap"):
        out.append(bags.dvrk_bag(folder / f"dvrk_{kind}", kind, seconds=0.3)[0])
    return out


# ---------------------------------------------------------------- parsers


def _parse_scenario(path: Path) -> None:
    from scenarios.schema import load_scenario

    load_scenario(path)


def _parse_campaign(path: Path) -> None:
    from scenarios.campaign import load_campaign

    load_campaign(path)


def _parse_jigsaws(path: Path) -> None:
    from twin.jigsaws.task import read_task

    read_task(path, "consensus")


def _parse_model(path: Path) -> None:
    from monitors.learn.model_folder import load_bundle

    load_bundle(path)


def _parse_rosbag(path: Path) -> None:
    from twin.ros.bag import read_bag

    read_bag(path)


PARSERS: dict[str, tuple[Callable[[Path], list[Path]], Callable[[Path], None]]] = {
    "scenario": (scenario_inputs, _parse_scenario),
    "campaign": (campaign_inputs, _parse_campaign),
    "jigsaws": (jigsaws_inputs, _parse_jigsaws),
    "model": (model_inputs, _parse_model),
    "rosbag": (rosbag_inputs, _parse_rosbag),
}


def _runner(parse: Callable[[Path], None]) -> Callable[[Path], str]:
    def run(path: Path) -> str:
        try:
            with warnings.catch_warnings():  # warnings (e.g. unused labels) are not failures
                warnings.simplefilter("ignore")
                parse(path)
        except InputError as exc:
            text = str(exc)
            if not text.strip():
                return "exit empty message"  # counted as a crash by fuzz.measure
            return "error"
        return "ok"

    return run


# ---------------------------------------------------------------- mutation


def retype(data: bytes, rng: np.random.Generator) -> bytes:
    """A value after a `:` or `,` replaced by another type, a huge number or nesting."""
    marks = [i for i, c in enumerate(data) if c in b":,"]
    if not marks:
        return fuzz.mutate(data, "zero", rng)
    i = marks[int(rng.integers(0, len(marks)))] + 1
    j = data.find(b"\n", i)
    j = len(data) if j < 0 else j
    value = _VALUES[int(rng.integers(0, len(_VALUES)))]
    return data[:i] + b" " + value.encode() + data[j:]


def _files(path: Path) -> list[Path]:
    return [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())


def _is_text(p: Path) -> bool:
    return p.suffix in (".yaml", ".json", ".txt", ".csv")


def mutate_input(src: Path, dst: Path, kind: str, rng: np.random.Generator) -> str:
    """Copy `src` (file or folder) to `dst` with one file mutated; returns that file's name."""
    if dst.parent.exists():
        shutil.rmtree(dst.parent)
    dst.parent.mkdir(parents=True)
    files = _files(src)
    target = files[int(rng.integers(0, len(files)))]
    if src.is_dir():
        shutil.copytree(src, dst)
        out = dst / target.relative_to(src)
    else:
        out = dst
    data = target.read_bytes()
    if kind == "retype":
        data = retype(data, rng) if _is_text(target) else fuzz.mutate(data, "bitflip", rng)
    else:
        data = fuzz.mutate(data, kind, rng)
    out.write_bytes(data)
    return target.name


MAX_FAILURES = 100  # kept in the result (the CLI prints the first 10)


def fuzz_parser(
    parser: str, cases: int, seed: int, timed: bool = True, only: Sequence[int] | None = None
) -> dict:
    """`cases` mutated inputs through one parser (or just the case numbers in `only`, to replay
    them): counts per outcome, mutation and mutated file, failures, and the largest traced
    peak and RSS growth of any case next to those of the unmutated inputs."""
    build, parse = PARSERS[parser]
    run = _runner(parse)
    kinds = (*fuzz.MUTATIONS, *TEXT_MUTATIONS)
    counts: Counter = Counter()
    by_mutation: dict[str, Counter] = {k: Counter() for k in kinds}
    by_file: Counter = Counter()  # which file of the inputs each case mutated
    failures: list[dict] = []
    peaks = {"traced": [0, None], "rss_growth": [0, None]}  # bytes, case
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "in").mkdir()
        inputs = build(folder / "in")
        for p in inputs:  # warm-up: imports, caches
            run(p)
        measured = [fuzz.measure(run, p) for p in inputs]
        base = {i: fuzz.Baseline(*m[1:3]) for i, m in enumerate(measured)}
        t0 = time.perf_counter()
        for case in range(cases) if only is None else only:
            kind = kinds[case % len(kinds)]
            rng = np.random.default_rng([seed, case])
            src = int(rng.integers(0, len(inputs)))
            dst = folder / "case" / inputs[src].name  # (a JIGSAWS folder's name is its task)
            name = mutate_input(inputs[src], dst, kind, rng)
            by_file[name] += 1
            out, peak, _, detail, rss = fuzz.judged(run, dst, base[src], timed)
            for key, value in (("traced", peak), ("rss_growth", rss)):
                if value > peaks[key][0]:
                    peaks[key] = [value, case]
            counts[out] += 1
            by_mutation[kind][out] += 1
            if out in ("crash", "memory", "slow") and len(failures) < MAX_FAILURES:
                failures.append(
                    {"case": case, "parser": parser, "input": inputs[src].name, "file": name,
                     "mutation": kind, "outcome": out, "detail": detail, "rss_growth": rss}
                )  # fmt: skip
        seconds = time.perf_counter() - t0
    return {
        "parser": parser,
        "cases": cases,
        "seed": seed,
        "seconds": round(seconds, 1),
        "counts": dict(counts),
        "by_mutation": {k: dict(c) for k, c in by_mutation.items()},
        "by_file": dict(by_file),
        "failures": failures,
        "peaks": {
            "unmutated": {
                p.name: {"traced": m[1], "rss_growth": m[4]}
                for p, m in zip(inputs, measured, strict=True)
            },
            "max": {k: {"bytes": v, "case": c} for k, (v, c) in peaks.items()},
            "max_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        },
    }
