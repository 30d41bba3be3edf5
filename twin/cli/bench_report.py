"""The result of `twin bench` as a table, its targets, and the keys every bench JSON has."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

# The targets: name -> (where the value is in the result, bound); docs/performance.md
# "Targets" lists the same (tests/test_bench_check.py holds them equal; `make bench-check`
# reads the page). Figures a run has not measured (the grid runs: no key) are left out.
TARGETS: dict[str, tuple[tuple[str, ...], str, float]] = {
    "monitor_step_p99_us": (("monitor_step_us", "p99"), "<=", 50.0),  # model ticks included
    "monitor_step_p50_us": (("monitor_step_us", "p50"), "<=", 20.0),
    # the slowest model-tick sample on-CPU: under a third of the 1 ms Raven cycle
    "monitor_step_max_tick_cpu_us": (("monitor_step_cpu_us", "max_tick"), "<=", 300.0),
    "ratio_p99": (("ratio_p99",), ">=", 20.0),  # published / ours, same run
    "offline_x_realtime": (("offline_x_realtime",), ">=", 1000.0),
    "replay_x_realtime": (("replay_x_realtime",), ">=", 60.0),
    "evaluate_paper_grid_s": (("evaluate_paper_grid_s",), "<=", 600.0),
    "campaign_paper_grid_s": (("campaign_paper_grid_s",), "<=", 300.0),
    "peak_rss_mb": (("peak_rss_mb",), "<=", 8000.0),
}


def _value(r: dict[str, Any], path: tuple[str, ...]) -> Any:
    for k in path:
        if not isinstance(r, dict) or k not in r:
            return None
        r = r[k]
    return r


def check_targets(r: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each target the result has a figure for: the value, the bound and whether it is met."""
    out = {}
    for name, (path, op, bound) in TARGETS.items():
        v = _value(r, path)
        if v is None:
            continue
        ok = v <= bound if op == "<=" else v >= bound
        out[name] = {"value": v, "target": f"{op} {bound:g}", "met": bool(ok)}
    return out


ROWS = (  # key, label (bench_stages puts the models' own labels in result["labels"])
    ("twin_step_us", "twin step (2 arms)"),
    ("envelope_step_us", "envelope step"),
    ("context_tick_us", "context tick"),
    ("detector_tick_us", "detector tick"),
    ("monitor_step_us", "MonitorStream.step, ours (backend fast)"),
    ("monitor_step_worst_us", "  ours, non-context CNN every tick"),
    ("monitor_step_onnx_us", "  ours, backend onnx"),
    ("monitor_step_torch_us", "  ours, eager torch"),
    ("paper_baseline_step_us", "MonitorStream.step, published (eager)"),
)


def format_table(r: dict[str, Any]) -> str:
    """The result as a text table (what `twin bench` prints)."""
    mach = r["machine"]
    lines = [
        f"machine: {mach['cpu']}, {mach['logical_cores']} logical cores, load "
        f"{' '.join(map(str, r['machine_start']['load_avg_1_5_15']))} (start) / "
        f"{' '.join(map(str, mach['load_avg_1_5_15']))} (end); torch {mach['torch']}, "
        f"onnxruntime {mach['onnxruntime']}, 1 thread",
        f"log: {r['log']['duration_s']:g} s, {r['log']['samples']} samples at "
        f"{r['log']['rate_hz']:g} Hz, arms {','.join(r['log']['arms'])}; models at "
        f"{r['log']['model_rate_hz']:g} Hz ({r['log']['classifier']}, size {r['log']['size']})",
        "",
        f"{'per input sample (µs)':<46}{'p50':>7}{'p99':>7}{'max':>7}{'cpu p99':>8}"
        f"{'cpu max':>8}{'n':>7}",
    ]
    labels = r.get("labels", {})
    for key, label in ROWS:
        label = labels.get(key, label)
        s = r.get(key)
        if not s or not s.get("n"):
            continue
        cpu = r.get(key.replace("_us", "_cpu_us"), {})
        c99, cmax = cpu.get("p99", math.nan), cpu.get("max", math.nan)
        lines.append(
            f"{label:<46}{s['p50']:>7.0f}{s['p99']:>7.0f}{s['max']:>7.0f}{c99:>8.0f}{cmax:>8.0f}"
            f"{s['n']:>7}"
        )
    d, mk = r["monitor_step_detail"], r["eager_torch_mkldnn"]
    lines += [
        f"  ours: model ticks on {100 * d.get('model_tick_fraction', d['tick_fraction']):.1f} %"
        f" of samples, spread over {d.get('handover_samples', 0)} samples after each (results"
        f" handed over {d.get('handover_ms', 0):g} ms later); tick work on"
        f" {100 * d['tick_fraction']:.1f} % of samples (those samples p50 "
        f"{d['tick_us']['p50']:.0f}, p99 {d['tick_us']['p99']:.0f}, max "
        f"{d['tick_us']['max']:.0f} µs wall, max {d['tick_cpu_us']['max']:.0f} µs on-CPU; other "
        f"samples p50 {d['no_tick_us']['p50']:.0f} µs); a detector model ran on "
        f"{100 * d['detector_ran_fraction']:.0f} % of ticks",
        f"ratio p99 published / ours: {r['ratio_p99']:.1f}x wall clock, "
        f"{r['ratio_p99_cpu']:.1f}x on-CPU; " + _worst_ratio(r),
        f"eager torch at its faster setting, oneDNN {'on' if mk['enabled'] else 'off'} "
        f"(published pipeline p50 {mk['probe_p50_us']['on']:.0f} µs on, "
        f"{mk['probe_p50_us']['off']:.0f} µs off)",
        f"offline Monitor.run: {r['offline']['samples_per_s']:,.0f} samples/s = "
        f"{r['offline_x_realtime']:.0f}x real time",
        f"replay with MCAP output: {r['replay_x_realtime']:.1f}x real time ({r['replay']['how']})",
        "  batch pieces on the whole log (s): "
        + ", ".join(f"{k.removesuffix('_s')} {v:.2f}" for k, v in r["replay"]["parts"].items()),
        "",
    ]
    for k, t in r["targets"].items():
        lines.append(f"target {k} {t['target']}: {t['value']:g} {'met' if t['met'] else 'MISSED'}")
    return "\n".join(lines)


def summary_keys() -> Iterable[str]:
    """The keys every bench JSON has (tests check them)."""
    return (
        "twin_step_us", "envelope_step_us", "context_tick_us", "detector_tick_us",
        "monitor_step_us", "monitor_step_cpu_us", "paper_baseline_step_us", "ratio_p99",
        "offline_x_realtime",
        "replay_x_realtime", "machine",
    )  # fmt: skip


def _worst_ratio(r: dict) -> str:
    """The ratio with a CNN on every tick of ours too, or why it is missing."""
    if "ratio_p99_worst" not in r:
        return "no CNN row: the model folder has no non-context baseline (--setup non-context)"
    return (
        f"with a CNN on every tick of ours too: {r['ratio_p99_worst']:.1f}x wall clock, "
        f"{r['ratio_p99_worst_cpu']:.1f}x on-CPU (a non-context CNN)"
    )
