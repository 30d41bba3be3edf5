"""The result of `twin bench` as a table, its targets, and the keys every bench JSON has."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

TARGETS = {
    "monitor_step_p99_us": 1000.0,  # every sample inside the 1 ms Raven II control cycle
    "ratio_p99": 3.0,
    "offline_x_realtime": 100.0,
    "replay_x_realtime": 20.0,
}


def check_targets(r: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each target: the value, the bound and whether it is met."""
    vals = {
        "monitor_step_p99_us": (r["monitor_step_us"]["p99"], "<="),
        "ratio_p99": (r["ratio_p99"], ">="),
        "offline_x_realtime": (r["offline_x_realtime"], ">="),
        "replay_x_realtime": (r["replay_x_realtime"], ">="),
    }
    out = {}
    for k, (v, op) in vals.items():
        bound = TARGETS[k]
        ok = v <= bound if op == "<=" else v >= bound
        out[k] = {"value": v, "target": f"{op} {bound:g}", "met": bool(ok)}
    return out


ROWS = (
    ("twin_step_us", "twin step (2 arms)"),
    ("envelope_step_us", "envelope step"),
    ("context_tick_us", "context tick (features, TCN, Markov)"),
    ("detector_tick_us", "detector tick (CNN, onnxruntime)"),
    ("monitor_step_us", "MonitorStream.step, ours (backend fast)"),
    ("monitor_step_worst_us", "  ours, a detector CNN every tick"),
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
        f"{'per input sample (µs)':<38}{'p50':>8}{'p99':>9}{'max':>9}{'cpu p99':>9}{'n':>8}",
    ]
    for key, label in ROWS:
        s = r.get(key)
        if not s or not s.get("n"):
            continue
        cpu = r.get(key.replace("_us", "_cpu_us"), {}).get("p99", math.nan)
        lines.append(
            f"{label:<38}{s['p50']:>8.0f}{s['p99']:>9.0f}{s['max']:>9.0f}{cpu:>9.0f}{s['n']:>8}"
        )
    d, mk = r["monitor_step_detail"], r["eager_torch_mkldnn"]
    lines += [
        f"  ours: model ticks on {100 * d['tick_fraction']:.1f} % of samples "
        f"(tick p50 {d['tick_us']['p50']:.0f}, p99 {d['tick_us']['p99']:.0f} µs; other samples "
        f"p50 {d['no_tick_us']['p50']:.0f} µs); a detector CNN ran on "
        f"{100 * d['detector_ran_fraction']:.0f} % of ticks",
        f"ratio p99 published / ours: {r['ratio_p99']:.1f}x wall clock, "
        f"{r['ratio_p99_cpu']:.1f}x on-CPU; with a CNN on every tick of ours too: "
        f"{r.get('ratio_p99_worst', math.nan):.1f}x wall clock, "
        f"{r.get('ratio_p99_worst_cpu', math.nan):.1f}x on-CPU",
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
        "monitor_step_us", "paper_baseline_step_us", "ratio_p99", "offline_x_realtime",
        "replay_x_realtime", "machine",
    )  # fmt: skip
