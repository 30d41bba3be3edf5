"""The safety view of an evaluation: its per-setup keys, the causal bound, report rows.

`monitors.evaluation.evaluate` keeps per held-out recording its truth (`Truth`: gestures,
`erroneous`,
`fault_active`, `unsafe`, error onsets) and per setup its output (`Output`: alarm flag, ROC
score, the policy's alarm-event flags). This module turns those into `RunView`s and computes
with `monitors.evaluation.safety_metrics` (docs/alarms.md has the definitions):

- `setup_safety(truths, outs)`: `safety_summary` (run detection, early rate, lead, latency,
  false alarms per minute with the 95 % Poisson bound, alarms before fault onset, benign-fault
  alarms, `f1_weighted_trial`, `auc_trial_mean`) and the method's % early over all erroneous
  gestures (`early_pct_all_gestures`);
- `bound(truths)`: what any causal monitor can reach on the method's labels (`causal_bound`);
- `safety_table(results)`: the report.md rows of both views against the targets.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from monitors.evaluation.safety_metrics import (
    SAFETY_KEYS,
    RunView,
    causal_bound,
    early_pct_all_gestures,
    safety_summary,
)

__all__ = ["SAFETY_KEYS", "bound", "run_views", "safety_table", "setup_safety"]


def run_views(truths: Sequence, outs: Sequence | None = None) -> list[RunView]:
    """One RunView per held-out recording (the alarm all False without outputs)."""
    views = []
    for i, t in enumerate(truths):
        o = outs[i] if outs is not None else None
        n = len(t.t)
        views.append(
            RunView(
                t=t.t,
                alarm=o.alarm if o is not None else np.zeros(n, dtype=bool),
                erroneous=t.erroneous,
                fault_active=t.fault_active,
                unsafe=t.unsafe,
                error_onset=t.error_onset,
                score=o.score if o is not None else None,
                gesture=t.gesture,
                spans=getattr(o, "spans", None),
            )
        )
    return views


def setup_safety(truths: Sequence, outs: Sequence) -> dict[str, Any]:
    """The safety keys of one setup plus the method's % early (all erroneous gestures)."""
    views = run_views(truths, outs)
    out: dict[str, Any] = dict(safety_summary(views))
    out["early_pct_all_gestures"] = early_pct_all_gestures(views)
    kinds = [v.kind for v in views]
    out["runs"] = {k: kinds.count(k) for k in ("erroneous", "benign", "fault-free")}
    out["fault_free_minutes"] = float(sum(v.minutes for v in views if v.kind == "fault-free"))
    return out


def bound(truths: Sequence) -> dict[str, Any]:
    """The causal bound of the held-out recordings (docs/alarms.md)."""
    return causal_bound(run_views(truths))


# ---------------------------------------------------------------- report.md

TARGETS = (  # (key, title, target text, met?)
    ("false_alarms_per_min", "false alarms / min", "<= 0.3", lambda v: v <= 0.3),
    ("false_alarms_per_min_ub95", "FA / min, 95 % upper", "<= 0.6", lambda v: v <= 0.6),
    ("alarms_before_fault_rate", "alarms before fault", "<= 5 %", lambda v: v <= 0.05),
    ("run_detection_rate", "runs detected", ">= 95 %", lambda v: v >= 0.95),
    ("early_rate", "runs detected early", ">= 90 %", lambda v: v >= 0.90),
    ("lead_ms_median", "median lead (ms)", ">= 500", lambda v: v >= 500),
    ("latency_ms_median", "median latency (ms)", "-", None),
    ("benign_fault_alarm_rate", "benign-fault alarms", "-", None),
    ("only_envelope", "runs only the envelope detected", "-", None),
    ("only_learned", "runs only the learned part detected", "-", None),
    ("f1_weighted_trial", "f1_weighted_trial", ">= 0.90 (hybrid)", lambda v: v >= 0.90),
    ("auc_trial_mean", "auc_trial_mean", "-", None),
)


def _fmt(v: Any, std: Any = None) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    s = f"{v:.3f}" if abs(v) < 10 else f"{v:.0f}"
    if isinstance(std, float) and np.isfinite(std):
        s += f" ± {std:.3f}" if abs(v) < 10 else f" ± {std:.0f}"
    return s


def safety_table(setups: dict[str, dict], titles: dict[str, str]) -> list[str]:
    """Markdown lines: one row per setup, one column per safety key (mean ± std over seeds)."""
    head = ["setup"] + [f"{title} ({target})" for _, title, target, _ in TARGETS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for setup, d in setups.items():
        sv = d.get("safety") or {}
        sd = d.get("safety_std") or {}
        cells = [_fmt(sv.get(k), sd.get(k) if isinstance(sd, dict) else None) for k, *_ in TARGETS]
        lines.append(f"| {titles.get(setup, setup)} | " + " | ".join(cells) + " |")
    return lines
