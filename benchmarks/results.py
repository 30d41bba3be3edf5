"""Write the generated results tables of README.md, docs/results.md and docs/performance.md
from the JSON outputs kept in docs/results/, or check that the pages still agree with them.

    .venv/bin/python benchmarks/results.py            # `make results`: rewrite the blocks
    .venv/bin/python benchmarks/results.py --check    # exit 1, naming every block that differs
    .venv/bin/python benchmarks/results.py --bench B.json  # `make results BENCH=B.json`: a new
                                                      # `twin bench --json` output, then rewrite

A generated block sits in a page between two marker comments, each on a line of its own:

    <!-- results:begin NAME -->
    ... (written by this script; edit the JSON or the script, not the page)
    <!-- results:end NAME -->

NAME picks the table (BLOCKS below) and so the JSON files it is made from. Every table names
the command that produced its JSON: `protocol.command` of a `twin evaluate --json` file, the
options recorded in a `twin bench --json` file, or, for a JSON that records no command
(`twin demo`'s results.json), the command given in SOURCES. Nothing here imports the
project: it reads JSON and writes markdown.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = ("README.md", "docs/results.md", "docs/performance.md")
RESULTS_DIR = "docs/results"
MARKER = re.compile(r"^<!-- results:(begin|end) ([A-Za-z0-9_-]+) -->$", re.M)  # own line


class ResultsError(Exception):
    """A missing or unreadable JSON, or markers that do not pair up."""


@dataclass(frozen=True)
class Source:
    """One JSON file in docs/results/ and how it is made."""

    file: str
    kind: str  # "evaluate" | "demo" | "bench"
    command: str = ""  # for a JSON that does not record its own command
    written: str = ""  # where the command writes it, when not in place (then copied here)


SOURCES: dict[str, Source] = {
    "demo": Source(
        "demo.json",
        "demo",
        command="twin demo --no-view",
        written="out/demo/results.json",
    ),
    "demo_eval": Source("demo_eval.json", "evaluate"),
    "np_loso": Source("np_loso.json", "evaluate"),
    "kt_loso": Source("kt_loso.json", "evaluate"),
    "bench": Source("bench.json", "bench"),
}

SETUPS = ("non-context", "learned", "perfect-boundaries", "envelope", "hybrid")
# `twin bench` options and their defaults (twin/cli/bench.py): the command line of a bench
# JSON is "twin bench" plus every option that differs from these, then --json.
BENCH_DEFAULTS = {
    "quick": False,
    "models": None,
    "size": "full",
    "duration": None,
    "samples": None,
    "baseline_samples": None,
    "seed": 0,
    "quiet": False,
    "grid": None,
    "grid_campaign": None,
    "threads": 1,
}
# Gesture accuracy targets of the LOSO evaluations (with the prior).
GESTURE_TARGETS = {"np_loso": 0.80, "kt_loso": 0.87}


# --- loading ------------------------------------------------------------------------------


class Results:
    """The JSON files of one results folder, read once each."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._cache: dict[str, dict] = {}

    def __call__(self, name: str) -> dict:
        if name not in self._cache:
            path = self.folder / SOURCES[name].file
            try:
                self._cache[name] = json.loads(path.read_text())
            except FileNotFoundError:
                raise ResultsError(f"{path} is missing") from None
            except (OSError, ValueError) as e:
                raise ResultsError(f"{path} is not readable JSON: {e}") from None
        return self._cache[name]

    def command(self, name: str) -> str:
        """The command line that produced a source's JSON."""
        src, d = SOURCES[name], self(name)
        if src.kind == "bench":
            return bench_command(d.get("options", {}))
        recorded = (d.get("protocol") or {}).get("command")
        if recorded:
            return recorded
        if src.command:
            return src.command
        raise ResultsError(f"{self.folder / src.file} records no protocol.command")


def bench_command(opts: dict) -> str:
    parts = ["twin bench"]
    for key, default in BENCH_DEFAULTS.items():
        value = opts.get(key, default)
        if value == default:
            continue
        flag = "--" + key.replace("_", "-")
        parts.append(flag if value is True else f"{flag} {value}")
    if opts.get("json"):
        parts.append(f"--json {opts['json']}")
    return " ".join(parts)


# --- number formatting --------------------------------------------------------------------


def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def num(v, spec: str = ".3f", scale: float = 1.0) -> str:
    """A number, or "n/a" for a missing or non-finite one."""
    return format(v * scale, spec) if _finite(v) else "n/a"


def pm(d: dict, key: str, spec: str = ".3f", scale: float = 1.0) -> str:
    """d[key], with "± std" when the JSON holds a finite d[key + "_std"] (several seeds)."""
    text = num(d.get(key), spec, scale)
    std = d.get(f"{key}_std")
    return f"{text} ± {num(std, spec, scale)}" if _finite(std) and text != "n/a" else text


def signed_ms(d: dict, key: str) -> str:
    """Milliseconds with their sign (+ = early), 0 without one."""
    text = pm(d, key, "+.0f")
    head, sep, tail = text.partition(" ± ")
    return ("0" if head in ("+0", "-0") else head) + sep + tail


def minutes(seconds) -> str:
    if not _finite(seconds):
        return "n/a"
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def table(header: Iterable[str], rows: Iterable[Iterable[str]]) -> str:
    header = list(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def verdict(target: dict | None, unit: str = "") -> str:
    """A bench target as "<= 100 µs: met"."""
    if not target:
        return ""
    return f"{target['target']}{unit}: {'met' if target.get('met') else '**missed**'}"


# --- the pieces of the tables -------------------------------------------------------------


def run_line(r: Results, name: str) -> str:
    """The command, where its JSON is kept, and what the run was."""
    src, d = SOURCES[name], r(name)
    where = f"docs/results/{src.file}"
    if src.written:
        where += f" (the run's {src.written}, copied)"
    p = d.get("protocol") or {}
    facts = []
    if p.get("preset"):
        facts.append(f"preset {p['preset']}")
    if p.get("split"):
        folds = f", {p['n_folds']} folds" if p.get("n_folds") else ""
        facts.append(f"split {p['split']}{folds}")
    if p.get("seeds"):
        seeds = p["seeds"]
        facts.append(("seed " if len(seeds) == 1 else "seeds ") + ",".join(map(str, seeds)))
    n = d.get("n_test_recordings", p.get("n_test_recordings"))
    if n is not None:
        facts.append(f"{n} held-out recordings")
    if _finite(p.get("elapsed_s")):
        facts.append(f"wall time {minutes(p['elapsed_s'])}")
    facts = f" ({'; '.join(facts)})" if facts else ""
    return f"`{r.command(name)}`{facts}; JSON: {where}."


def gesture_rows(g: dict) -> list[list[str]]:
    raw = g.get("raw") or {}
    raw_std = g.get("raw_std") or {}
    raw = raw | {f"{k}_std": v for k, v in raw_std.items()}
    rows = []
    for label, d in (("with the prior", g), ("raw (no prior)", raw)):
        rows.append(
            [label, pm(d, "accuracy", ".2f", 100.0)]
            + [pm(d, k, ".1f") for k in ("edit", "f1@10", "f1@25", "f1@50")]
            + [signed_ms(d, "jitter_ms_mean")]
        )
    return rows


GESTURE_HEADER = ("gestures", "accuracy %", "edit", "F1@10", "F1@25", "F1@50", "jitter ms")


def setup_rows(d: dict, cols: list[tuple[str, Callable[[dict], str]]]) -> list[list[str]]:
    setups = d.get("setups") or {}
    return [[s] + [f(setups[s]) for _, f in cols] for s in SETUPS if s in setups]


def _col(key: str, spec: str = ".3f", scale: float = 1.0):
    return lambda s: pm(s, key, spec, scale)


def _fa(s: dict) -> str:
    text = pm(s, "false_alarms_per_min", ".2f")
    ub = s.get("false_alarms_per_min_ub95")
    return f"{text} ({num(ub, '.2f')})" if _finite(ub) else text


def _only(s: dict) -> str:
    env, learned = s.get("only_envelope"), s.get("only_learned")
    if not (_finite(env) and _finite(learned)):
        return "n/a"
    return f"{env:.0f} / {learned:.0f}"


def causal_line(d: dict) -> str:
    cb = d.get("causal_bound") or {}
    if not _finite(cb.get("tpr_bound")):
        return ""
    return (
        f"Causal bound on these held-out runs (erroneous samples at or after a run's first "
        f"fault): per-sample TPR <= {num(cb['tpr_bound'])}, F1 <= {num(cb.get('f1_bound'))}."
    )


# --- the blocks ---------------------------------------------------------------------------


def block_demo(r: Results) -> str:
    d = r("demo")
    g = d.get("gesture") or {}
    cols = [
        ("AUC", _col("auc")),
        ("F1", _col("f1")),
        ("reaction ms (mean)", lambda s: signed_ms(s, "reaction_ms_mean")),
        ("early %", _col("early_pct", ".0f")),
        ("false alarms / min", _col("false_alarms_per_min", ".2f")),
    ]
    return "\n".join(
        [
            run_line(r, "demo"),
            "",
            table(["setup"] + [c for c, _ in cols], setup_rows(d, cols)),
            "",
            f"Gesture accuracy {num(g.get('accuracy'), '.2f', 100.0)} % with the prior, "
            f"{num((g.get('raw') or {}).get('accuracy'), '.2f', 100.0)} % raw; "
            f"{d.get('n_test_samples', 'n/a'):,} held-out samples.",
        ]
    )


def block_evaluation(r: Results, name: str, detection: bool = True) -> str:
    d = r(name)
    p = d.get("protocol") or {}
    parts = [run_line(r, name), "", table(GESTURE_HEADER, gesture_rows(d.get("gesture") or {}))]
    if not detection:
        return "\n".join(parts)
    cols = [
        ("AUC", _col("auc")),
        ("identity AUC", _col("identity_auc")),
        ("F1", _col("f1")),
        ("TPR", _col("tpr")),
        ("TNR", _col("tnr")),
        ("segment F1", _col("segment_f1")),
        (
            "reaction ms (mean / median)",
            lambda s: f"{signed_ms(s, 'reaction_ms_mean')} / {signed_ms(s, 'reaction_ms_median')}",
        ),
        ("early %", _col("early_pct", ".0f")),
        ("false alarms / min", _col("false_alarms_per_min", ".2f")),
    ]
    parts += ["", table(["setup"] + [c for c, _ in cols], setup_rows(d, cols))]
    base = d.get("baselines") or {}
    extra = []
    if _finite(base.get("identity_auc_true_gesture")):
        extra.append(
            f"Gesture-identity baseline on the true gestures: AUC "
            f"{pm(base, 'identity_auc_true_gesture')}."
        )
    if _finite(p.get("train_s_mean")):
        extra.append(
            f"Training per fold {p['train_s_mean']:.0f} s on average "
            f"({num(p.get('train_s_max'), '.0f')} s at most)."
        )
    if extra:
        parts += ["", " ".join(extra)]
    return "\n".join(parts)


def block_col(r: Results, name: str) -> str:
    """The safety view: runs, leads and false alarms on fault-free recordings."""
    d = r(name)
    cols = [
        ("runs detected %", _col("run_detection_rate", ".1f", 100.0)),
        ("early %", _col("early_rate", ".1f", 100.0)),
        ("median lead ms", lambda s: signed_ms(s, "lead_ms_median")),
        ("median latency ms", _col("latency_ms_median", ".0f")),
        ("false alarms / min (95 % bound)", _fa),
        ("alarms before fault %", _col("alarms_before_fault_rate", ".1f", 100.0)),
        ("runs only the envelope / only the learned part caught", _only),
        ("`f1_weighted_trial`", _col("f1_weighted_trial")),
    ]
    hyb = ((d.get("setups") or {}).get("hybrid") or {}).get("safety") or {}
    runs = hyb.get("runs") or {}
    counts = ", ".join(f"{v:.0f} {k}" for k, v in runs.items() if _finite(v))
    minutes_ff = hyb.get("fault_free_minutes")
    head = f"Held-out runs: {counts}" if counts else "Held-out runs"
    if _finite(minutes_ff):
        head += f" ({minutes_ff:.1f} min of fault-free recordings)"
    parts = [head + ".", "", table(["setup"] + [c for c, _ in cols], setup_rows(d, cols))]
    if line := causal_line(d):
        parts += ["", line]
    return "\n".join(parts)


def block_jigsaws(r: Results) -> str:
    """README: gesture accuracy on both tasks, error detection on Needle_Passing."""
    runs, rows = [], []
    for name, task in (("np_loso", "Needle_Passing"), ("kt_loso", "Knot_Tying")):
        d = r(name)
        g = d.get("gesture") or {}
        acc, target = g.get("accuracy"), GESTURE_TARGETS[name]
        met = "met" if _finite(acc) and acc >= target else "**missed**"
        elapsed = (d.get("protocol") or {}).get("elapsed_s")
        runs.append(f"- {task}: `{r.command(name)}` ({minutes(elapsed)})")
        rows.append(
            [
                task,
                f"{pm(g, 'accuracy', '.2f', 100.0)} %",
                f"{num((g.get('raw') or {}).get('accuracy'), '.2f', 100.0)} %",
                pm(g, "edit", ".1f"),
                f">= {target * 100:.0f} %: {met}",
            ]
        )
    np_setups = r("np_loso").get("setups") or {}
    hyb, perfect = np_setups.get("hybrid", {}), np_setups.get("perfect-boundaries", {})
    base = r("np_loso").get("baselines") or {}
    header = ("task", "gesture accuracy, with the prior", "raw", "edit, with the prior", "target")
    return "\n".join(
        runs
        + [
            "",
            table(header, rows),
            "",
            f"Error detection on Needle_Passing (the same run): hybrid AUC {pm(hyb, 'auc')}, "
            f"F1 {pm(hyb, 'f1')}; with perfect gesture boundaries AUC {pm(perfect, 'auc')}, "
            f"against {pm(base, 'identity_auc_true_gesture')} for the gesture-identity baseline.",
        ]
    )


def _stat(d: dict, key: str, field: str = "p50", spec: str = ".0f") -> str:
    return num((d.get(key) or {}).get(field), spec)


def _machine(d: dict) -> str:
    m = d.get("machine_start") or d.get("machine") or {}
    load = (m.get("load_avg_1_5_15") or [None])[0]
    bits = [
        f"{m.get('cpu', '?')}, {m.get('logical_cores', '?')} logical cores",
        f"load {num(load, '.2f')} at the start",
        f"torch {m.get('torch', '?')}, onnxruntime {m.get('onnxruntime', '?')}, "
        f"{m.get('torch_threads', '?')} thread",
    ]
    return "; ".join(bits)


def bench_head(r: Results) -> str:
    d = r("bench")
    log = d.get("log") or {}
    return (
        f"`{r.command('bench')}`: a {num(log.get('duration_s'), '.0f')} s two-arm log at "
        f"{num(log.get('rate_hz'), '.0f')} Hz, models at {num(log.get('model_rate_hz'), '.0f')} "
        f"Hz, one core ({_machine(d)}); the run took {minutes(d.get('elapsed_s'))}."
    )


def block_bench(r: Results) -> str:
    """README: the bench's headline figures against their targets."""
    d = r("bench")
    t = d.get("targets") or {}
    ms = d.get("monitor_step_us") or {}
    base = d.get("paper_baseline_step_us") or {}
    medians = " / ".join(
        _stat(d, k, spec=".0f")
        for k in ("twin_step_us", "envelope_step_us", "context_tick_us", "detector_tick_us")
    )
    rows = [
        [
            "`MonitorStream.step` per 1 kHz sample, model ticks included (backend `fast`)",
            f"median {num(ms.get('p50'), '.1f')} µs, p99 {num(ms.get('p99'), '.1f')} µs",
            f"median {verdict(t.get('monitor_step_p50_us'), ' µs')}; "
            f"p99 {verdict(t.get('monitor_step_p99_us'), ' µs')}",
        ],
        [
            "slowest sample with model-tick work (on-CPU)",
            f"{num((d.get('monitor_step_cpu_us') or {}).get('max_tick'), '.0f')} µs",
            verdict(t.get("monitor_step_max_tick_cpu_us"), " µs"),
        ],
        [
            "the published architecture, same run (eager torch)",
            f"median {num(base.get('p50'), '.0f')} µs, p99 {num(base.get('p99'), '.0f')} µs",
            "",
        ],
        [
            "p99 ratio published / ours",
            f"{num(d.get('ratio_p99'), '.1f')}x",
            verdict(t.get("ratio_p99"), "x"),
        ],
        ["twin step / envelope step / context tick / detector tick (median)", f"{medians} µs", ""],
        [
            "offline `Monitor.run`",
            f"{num(d.get('offline_x_realtime'), '.0f')}x real time",
            verdict(t.get("offline_x_realtime"), "x"),
        ],
        [
            "`twin replay --fast` with MCAP output",
            f"{num(d.get('replay_x_realtime'), '.1f')}x real time",
            verdict(t.get("replay_x_realtime"), "x"),
        ],
    ]
    return "\n".join([bench_head(r), "", table(("what", "measured", "target"), rows)])


BENCH_ROWS = (
    ("twin step (2 arms)", "twin_step"),
    ("envelope step", "envelope_step"),
    (None, "context_tick"),
    (None, "detector_tick"),
    ("**`MonitorStream.step`, ours** (backend `fast`)", "monitor_step"),
    ("ours, a non-context CNN on every tick", "monitor_step_worst"),
    ("ours, backend `onnx`", "monitor_step_onnx"),
    ("ours, eager torch", "monitor_step_torch"),
    ("**`MonitorStream.step`, published architecture** (eager)", "paper_baseline_step"),
)


def block_bench_full(r: Results) -> str:
    """docs/performance.md: every timed stage, the ratios, offline, replay and the targets."""
    d = r("bench")
    labels = d.get("labels") or {}
    rows = []
    for label, key in BENCH_ROWS:
        wall, cpu = d.get(f"{key}_us"), d.get(f"{key}_cpu_us")
        if not wall:
            continue
        label = label or labels.get(f"{key}_us", key.replace("_", " "))
        cpu = cpu or {}
        rows.append(
            [label]
            + [num(wall.get(k), ",.0f") for k in ("p50", "p99", "max")]
            + [num(cpu.get(k), ",.0f") for k in ("p99", "max")]
            + [f"{wall.get('n', 0):,}"]
        )
    header = ("per input sample (µs)", "p50", "p99", "max", "on-CPU p99", "on-CPU max", "n")
    detail = d.get("monitor_step_detail") or {}
    tick, tick_cpu = detail.get("tick_us") or {}, detail.get("tick_cpu_us") or {}
    no_tick = detail.get("no_tick_us") or {}
    lines = [bench_head(r), "", table(header, rows), ""]
    if tick:
        handover = detail.get("handover_samples")
        spread = (
            f", each spread over the {handover} samples after it (results handed over "
            f"{num(detail.get('handover_ms'), 'g')} ms later; tick work on "
            f"{num(detail.get('tick_fraction'), '.1%')} of the samples)"
            if handover
            else ""
        )
        share = detail.get("model_tick_fraction", detail.get("tick_fraction"))
        lines.append(
            f"- Ours: model ticks on {num(share, '.1%')} of the samples{spread} "
            f"(tick-work samples p50 {num(tick.get('p50'), '.0f')}, "
            f"p99 {num(tick.get('p99'), '.0f')}, "
            f"max {num(tick.get('max'), '.0f')} µs wall, {num(tick_cpu.get('max'), '.0f')} µs "
            f"on-CPU; other samples p50 {num(no_tick.get('p50'), '.0f')} µs)."
        )
    lines.append(
        f"- Ratio of the p99s, published / ours: **{num(d.get('ratio_p99'), '.1f')}x** wall "
        f"clock, {num(d.get('ratio_p99_cpu'), '.1f')}x on-CPU "
        f"({num(d.get('ratio_p99_worst'), '.1f')}x against ours with a non-context CNN on "
        f"every tick)."
    )
    mk = d.get("eager_torch_mkldnn") or {}
    probe = mk.get("probe_p50_us") or {}
    if probe:
        lines.append(
            f"- Eager torch at its faster setting: oneDNN {'on' if mk.get('enabled') else 'off'} "
            f"(published pipeline p50 {num(probe.get('on'), '.0f')} µs on, "
            f"{num(probe.get('off'), '.0f')} µs off)."
        )
    off = d.get("offline") or {}
    lines.append(
        f"- Offline `Monitor.run`: {num(off.get('samples_per_s'), ',.0f')} samples/s = "
        f"**{num(off.get('x_realtime'), '.0f')}x real time**."
    )
    rep = d.get("replay") or {}
    if rep:
        parts = ", ".join(
            f"{k.removesuffix('_s')} {num(v, '.2f')} s" for k, v in (rep.get("parts") or {}).items()
        )
        lines.append(
            f"- `twin replay --fast` with MCAP output: **{num(rep.get('x_realtime'), '.1f')}x "
            f"real time** ({num(rep.get('seconds'), '.2f')} s for the log); the pieces as "
            f"whole-log batch calls: {parts}."
        )
    targets = d.get("targets") or {}
    trows = [
        [
            f"`{k}` {v.get('target', '')}",
            num(v.get("value"), ",.1f"),
            "met" if v.get("met") else "**missed**",
        ]
        for k, v in targets.items()
    ]
    if trows:
        lines += [
            "",
            table(("target (`TARGETS` in twin/cli/bench_report.py)", "measured", ""), trows),
        ]
    if _finite(d.get("evaluate_paper_grid_s")):
        lines += [
            "",
            f"With `--grid`: campaign of the paper grid {minutes(d.get('campaign_paper_grid_s'))}, "
            f"its evaluation {minutes(d.get('evaluate_paper_grid_s'))}, peak memory "
            f"{num(d.get('peak_rss_mb'), ',.0f')} MB over the process tree.",
        ]
    return "\n".join(lines)


def block_sources(r: Results) -> str:
    """docs/results.md: every JSON, the command that made it and its wall time."""
    rows = []
    for name, src in SOURCES.items():
        d = r(name)
        elapsed = (d.get("protocol") or {}).get("elapsed_s", d.get("elapsed_s"))
        then = f"copy {src.written} here" if src.written else "written in place"
        rows.append([f"docs/results/{src.file}", f"`{r.command(name)}`", then, minutes(elapsed)])
    return table(("JSON", "command", "afterwards", "wall time"), rows)


BLOCKS: dict[str, Callable[[Results], str]] = {
    "demo": block_demo,
    "demo-eval": lambda r: block_evaluation(r, "demo_eval"),
    "demo-eval-safety": lambda r: block_col(r, "demo_eval"),
    "np-loso": lambda r: block_evaluation(r, "np_loso"),
    "np-loso-safety": lambda r: block_col(r, "np_loso"),
    "kt-loso": lambda r: block_evaluation(r, "kt_loso", detection=False),
    "jigsaws": block_jigsaws,
    "bench": block_bench,
    "bench-full": block_bench_full,
    "sources": block_sources,
}


# --- pages --------------------------------------------------------------------------------


def blocks_in(text: str, page: str = "page") -> list[tuple[str, int, int]]:
    """(name, start of the body, end of the body) of every block, in order; the markers must
    pair up (begin NAME ... end NAME, not nested, each name once)."""
    found, open_at, seen = [], None, set()
    for m in MARKER.finditer(text):
        kind, name = m.group(1), m.group(2)
        if kind == "begin":
            if open_at is not None:
                raise ResultsError(f"{page}: block '{open_at[0]}' is not closed before '{name}'")
            if name in seen:
                raise ResultsError(f"{page}: block '{name}' appears twice")
            open_at = (name, m.end())
            seen.add(name)
        else:
            if open_at is None or open_at[0] != name:
                raise ResultsError(f"{page}: 'results:end {name}' without its begin marker")
            found.append((name, open_at[1], m.start()))
            open_at = None
    if open_at is not None:
        raise ResultsError(f"{page}: block '{open_at[0]}' has no end marker")
    for name, _, _ in found:
        if name not in BLOCKS:
            raise ResultsError(f"{page}: unknown block '{name}' (known: {', '.join(BLOCKS)})")
    return found


def render(name: str, results: Results) -> str:
    """The body of a block as the page holds it: the generated text between two newlines."""
    return "\n" + BLOCKS[name](results).rstrip("\n") + "\n"


def regenerate(text: str, results: Results, page: str = "page") -> tuple[str, list[str]]:
    """The page with every block rewritten, and the names of the blocks that changed."""
    out, pos, changed = [], 0, []
    for name, start, end in blocks_in(text, page):
        body = render(name, results)
        if text[start:end] != body:
            changed.append(name)
        out += [text[pos:start], body]
        pos = end
    out.append(text[pos:])
    return "".join(out), changed


def check(root: Path = ROOT, results_dir: Path | None = None, pages=PAGES) -> list[str]:
    """One line per block that differs from what the JSONs give (and per problem)."""
    results = Results(results_dir or Path(root) / RESULTS_DIR)
    problems = []
    for page in pages:
        path = Path(root) / page
        if not path.exists():
            continue
        try:
            _, changed = regenerate(path.read_text(), results, page)
        except ResultsError as e:
            problems.append(str(e))
            continue
        problems += [
            f"{page}: block '{name}' differs from what {RESULTS_DIR}/ gives (run `make results`)"
            for name in changed
        ]
    return problems


def write(root: Path = ROOT, results_dir: Path | None = None, pages=PAGES) -> list[str]:
    """Rewrite the blocks of every page; the pages that changed."""
    results = Results(results_dir or Path(root) / RESULTS_DIR)
    new = {}
    for page in pages:  # render everything before writing anything
        path = Path(root) / page
        if path.exists():
            text, changed = regenerate(path.read_text(), results, page)
            if changed:
                new[path] = (page, text)
    for path, (_, text) in new.items():
        path.write_text(text)
    return [page for page, _ in new.values()]


BENCH_KEYS = ("monitor_step_us", "paper_baseline_step_us", "targets", "machine", "options")


def adopt_bench(path: Path, results_dir: Path) -> Path:
    """Copy a `twin bench --json` output to RESULTS_DIR/bench.json (the bench blocks' source)
    after checking that it is one."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ResultsError(f"{path}: not a readable JSON ({e})") from None
    missing = [k for k in BENCH_KEYS if not isinstance(d, dict) or k not in d]
    if missing:
        raise ResultsError(f"{path}: not a twin bench --json output (no {', '.join(missing)})")
    dest = Path(results_dir) / SOURCES["bench"].file
    dest.write_text(json.dumps(d, indent=1) + "\n")
    return dest


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if they differ")
    ap.add_argument("--root", default=str(ROOT), help="the project folder (default: this one)")
    ap.add_argument("--results", help=f"the JSON folder (default: ROOT/{RESULTS_DIR})")
    ap.add_argument("--bench", metavar="B.json", help="first adopt this twin bench --json output")
    args = ap.parse_args(argv)
    root, results_dir = Path(args.root), Path(args.results) if args.results else None
    try:
        if args.bench:
            dest = adopt_bench(Path(args.bench), results_dir or root / RESULTS_DIR)
            print(f"results: {args.bench} -> {dest}")
        if args.check:
            problems = check(root, results_dir)
            for line in problems:
                print(line, file=sys.stderr)
            if not problems:
                print(f"results: {', '.join(PAGES)} agree with {RESULTS_DIR}/")
            return 1 if problems else 0
        changed = write(root, results_dir)
    except ResultsError as e:
        print(f"results: {e}", file=sys.stderr)
        return 2
    print("results: rewrote " + (", ".join(changed) if changed else "nothing (up to date)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
