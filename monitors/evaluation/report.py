"""report.md: the method's tables from results.json (aggregated over seeds), with the
definitions of every number. `monitors.evaluation.evaluate` computes results.json."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from monitors.alarms.fusion import SETUP_TITLES
from twin.types import gesture_key


def _f(x: Any, nd: int = 3, scale: float = 1.0) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x * scale:.{nd}f}"


def _pm(d: dict, key: str, nd: int = 3, scale: float = 1.0) -> str:
    s = d.get(f"{key}_std")
    base = _f(d.get(key), nd, scale)
    if s is None or (isinstance(s, float) and not np.isfinite(s)) or base == "n/a":
        return base
    return f"{base} ± {_f(s, nd, scale)}"


DEFINITIONS = """\
## Definitions

- **Held-out only**: every number below is computed on recordings of the held-out fold of
  the split; the fold's training part is split once more (`validation_split`) for early
  stopping and the alarm thresholds. With `--models`, recordings named in the model's
  training set are left out.
- **Per-sample detection** (TPR, TNR, PPV, NPV, F1, AUC): each gesture-labelled input sample
  of each held-out recording is one case (unlabelled frames, e.g. untranscribed JIGSAWS
  trials, carry no error label and are left out); truth = erroneous flag, decision = fused
  alarm, counts pooled over all recordings (micro average). The whole gesture in which an
  error manifests is labelled erroneous (as in the method), so its part before the fault
  began is a false negative for every causal monitor.
- **Erroneous-gesture (segment) detection**: a segment is a maximal run of one true gesture
  with one erroneous flag; it is flagged when an alarm fires anywhere inside it. Segment TPR =
  flagged erroneous segments / erroneous segments; TNR = unflagged normal segments / normal
  segments; PPV, F1 from the same counts.
- **ROC score**: p_unsafe for `learned` and `non-context`; for `envelope` the rule margin
  (max over rules and arms of the exceedance beyond the bound divided by the bound's range;
  > 0 = violated); for `hybrid` and `perfect-boundaries` max(p_unsafe, envelope violated ? 1 :
  0).
- **Gesture-identity baseline**: a sample's score is its gesture's share of erroneous samples
  in the fold's training part (no kinematics). "true" uses the true gesture; beside each setup
  the gesture that setup acted on.
- **Reaction time** = time of the error - time of the first alarm inside the erroneous gesture
  (positive = before the error manifests; JIGSAWS: the error time is the gesture start);
  missed gestures are counted, not averaged. **% early** = share of detected erroneous
  gestures with positive reaction time.
- **False alarms / min**: alarm events (rising edges) on held-out recordings with gesture
  labels, no injected fault and no erroneous sample, per minute of them.
- **Compute**: `MonitorRun.compute_s` (twin + features + models + envelope + fusion, batch
  path) per input sample.
- **Gestures**: frame accuracy pooled over labelled frames, edit score averaged per trial,
  F1@k from pooled segment counts, jitter = true onset - first report (positive = early);
  "with the prior" = filtered by the model's gesture prior (explicit-duration by default,
  `--prior`), "raw" = the classifier's causal argmax.
- With several seeds: mean ± std (sample std) over seeds.
"""


def report_markdown(results: dict[str, Any], plots: Sequence[str] = ()) -> str:
    """report.md: the method's tables from results.json (aggregated over seeds)."""
    p = results["protocol"]
    setups = results["setups"]
    lines = [
        f"# Evaluation: {p.get('data', '')}",
        "",
        f"- command: `{p.get('command', '')}`",
        f"- split: {p.get('split')} ({p.get('n_folds')} folds evaluated), seeds "
        f"{p.get('seeds')}, setups: {', '.join(setups)}",
        f"- recordings: {p.get('n_recordings')} ({p.get('n_test_recordings')} held-out "
        f"evaluations, {p.get('n_test_samples')} samples), input rate {p.get('input_rate_hz')} Hz"
        f"{' (decimated by ' + str(p['decimate']) + ')' if p.get('decimate', 1) > 1 else ''}",
        f"- training: {p.get('train_config')}",
        *([f"- model: {p['left_out_reason']}"] if p.get("left_out_reason") else []),
        f"- training time per fold: mean {_f(p.get('train_s_mean'), 1)} s, max "
        f"{_f(p.get('train_s_max'), 1)} s; whole evaluation {_f(p.get('elapsed_s'), 0)} s",
        "",
        DEFINITIONS,
    ]
    lines += _gesture_table(results) + _detection_table(setups) + _pipeline_table(results)
    lines += _safety_section(results)
    lines += _per_gesture_table(results) + _effects_table(results) + _fold_table(results)
    if plots:
        lines += ["## Plots", ""] + [f"![{Path(x).stem}]({Path(x).name})" for x in plots] + [""]
    return "\n".join(lines) + "\n"


def _safety_section(r: dict) -> list[str]:
    """The safety view per setup against its targets, and the causal bound."""
    from monitors.evaluation.safety_report import safety_table

    setups = r.get("setups", {})
    if not any(d.get("safety") for d in setups.values()):
        return []
    lines = ["## Safety view (docs/alarms.md)", ""] + safety_table(setups, SETUP_TITLES) + [""]
    b = r.get("causal_bound") or {}
    if b.get("tpr_bound") is not None:
        lines += [
            f"Causal bound on the method's labels: per-sample TPR <= {b['tpr_bound']:.3f}, "
            f"F1 <= {b['f1_bound']:.3f}, best causal f1_weighted_trial "
            f"{_f(b.get('f1_weighted_trial_oracle'))}: a causal monitor exceeds it only by "
            "alarming on fault-free prefixes.",
            "",
        ]
    for name, block in (r.get("test_sets") or {}).items():
        n = block.get("n_test_recordings")
        lines += [f"### Separate test set: {name} ({n} recordings, the first fold's model)", ""]
        lines += safety_table(block["setups"], SETUP_TITLES) + [""]
        lines += [
            "| setup | AUC | F1 | TPR | TNR | % early (all erroneous gestures) |",
            "|---|---|---|---|---|---|",
        ]
        for s, d in block["setups"].items():
            early = (d.get("safety") or {}).get("early_pct_all_gestures")
            lines.append(
                f"| {SETUP_TITLES.get(s, s)} | {_pm(d, 'auc')} | {_pm(d, 'f1')} | "
                f"{_pm(d, 'tpr')} | {_pm(d, 'tnr')} | {_f(early, 1)} |"
            )
        lines.append("")
    return lines


def _gesture_table(r: dict) -> list[str]:
    g = r["gesture"]
    raw = g.get("raw", {})
    raw_std = g.get("raw_std") or {}
    raw_d = raw | {f"{k}_std": v for k, v in raw_std.items()}
    rows = [
        "## Gesture classification (context estimator)",
        "",
        "| | accuracy (%) | edit | F1@10 | F1@25 | F1@50 | jitter mean (ms) | missed segments |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, d in (("with the prior", g), ("raw (no prior)", raw_d)):
        rows.append(
            f"| {label} | {_pm(d, 'accuracy', 2, 100)} | {_pm(d, 'edit', 1)} | "
            f"{_pm(d, 'f1@10', 1)} | {_pm(d, 'f1@25', 1)} | {_pm(d, 'f1@50', 1)} | "
            f"{_pm(d, 'jitter_ms_mean', 0)} | {_f(d.get('jitter_missed'), 0)} |"
        )
    return rows + [""]


def _detection_table(setups: dict) -> list[str]:
    rows = [
        "## Erroneous-gesture classification per setup",
        "",
        "Per sample (micro) and per erroneous gesture (segment level).",
        "",
        "| setup | TPR | TNR | PPV | NPV | F1 | segment TPR | segment TNR | segment PPV | "
        "segment F1 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s, d in setups.items():
        rows.append(
            f"| {SETUP_TITLES.get(s, s)} | {_pm(d, 'tpr')} | {_pm(d, 'tnr')} | {_pm(d, 'ppv')} | "
            f"{_pm(d, 'npv')} | {_pm(d, 'f1')} | {_pm(d, 'segment_tpr')} | "
            f"{_pm(d, 'segment_tnr')} | {_pm(d, 'segment_ppv')} | {_pm(d, 'segment_f1')} |"
        )
    return rows + [""]


def _pipeline_table(r: dict) -> list[str]:
    rows = [
        "## The whole pipeline per setup",
        "",
        "| setup | AUC | identity-baseline AUC | F1 | reaction mean (ms) | reaction median (ms) "
        "| % early | detected / missed | false alarms / min | compute (ms / sample) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s, d in r["setups"].items():
        rows.append(
            f"| {SETUP_TITLES.get(s, s)} | {_pm(d, 'auc')} | {_pm(d, 'identity_auc')} | "
            f"{_pm(d, 'f1')} | {_pm(d, 'reaction_ms_mean', 0)} | "
            f"{_pm(d, 'reaction_ms_median', 0)} | {_pm(d, 'early_pct', 1)} | "
            f"{_f(d.get('n_detected'), 0)} / {_f(d.get('n_missed'), 0)} | "
            f"{_pm(d, 'false_alarms_per_min', 2)} | {_pm(d, 'compute_ms_per_sample', 3)} |"
        )
    b = r.get("baselines", {})
    rows += [
        "",
        f"Gesture-identity-only baseline with the true gesture: AUC "
        f"{_pm(b, 'identity_auc_true_gesture')}. False alarms per minute pool "
        f"{_f(next(iter(r['setups'].values()), {}).get('fa_recordings'), 0)} fault-free "
        "held-out recordings per seed.",
        "",
    ]
    return rows


def _per_gesture_table(r: dict) -> list[str]:
    tr = r["sizes"]["train_mean_per_fold"]
    te = r["sizes"]["test"]
    setups = list(r["setups"])
    head = " | ".join(f"AUC {SETUP_TITLES.get(s, s)}" for s in setups)
    rows = [
        "## Per gesture: train/test sizes, % errors, AUC",
        "",
        "Sizes in input samples; training: mean over folds of a fold's training part (fit + "
        "validation); test: all held-out recordings (each is held out once); segments in "
        "brackets.",
        "",
        f"| gesture | train samples (segments) | train % err | test samples (segments) | "
        f"test % err | test erroneous segments | {head} |",
        "|---|---|---|---|---|---|" + "---|" * len(setups),  # 6 fixed columns + setups
    ]
    for g in sorted(set(tr) | set(te), key=gesture_key):
        a, b = tr.get(g, {}), te.get(g, {})
        pct_a = 100 * a["erroneous"] / a["samples"] if a.get("samples") else float("nan")
        pct_b = 100 * b["erroneous"] / b["samples"] if b.get("samples") else float("nan")
        aucs = " | ".join(_f(r["setups"][s].get("per_gesture_auc", {}).get(g)) for s in setups)
        rows.append(
            f"| {g} | {a.get('samples', 0):.0f} ({a.get('segments', 0):.0f}) | {_f(pct_a, 1)} | "
            f"{b.get('samples', 0)} ({b.get('segments', 0)}) | {_f(pct_b, 1)} | "
            f"{b.get('err_segments', 0)} | {aucs} |"
        )
    return rows + [""]


def _effects_table(r: dict) -> list[str]:
    est = "hybrid" if "hybrid" in r["setups"] else None
    perf = "perfect-boundaries" if "perfect-boundaries" in r["setups"] else None
    if not (est and perf):
        return []
    pg = r["gesture"].get("per_gesture", {})
    e, p = r["setups"][est]["per_gesture"], r["setups"][perf]["per_gesture"]
    rows = [
        "## The pipeline's effects per gesture (hybrid: estimated gestures vs perfect boundaries)",
        "",
        "| gesture | jitter mean (ms) | gesture accuracy (%) | reaction estimated (ms) | "
        "reaction perfect (ms) | F1 estimated | F1 perfect | erroneous segments |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for g in sorted(set(pg) | set(e), key=gesture_key):
        a, b, c = pg.get(g, {}), e.get(g, {}), p.get(g, {})
        rows.append(
            f"| {g} | {_f(a.get('jitter_ms_mean'), 0)} | {_f(a.get('accuracy'), 1, 100)} | "
            f"{_f(b.get('reaction_ms_mean'), 0)} | {_f(c.get('reaction_ms_mean'), 0)} | "
            f"{_f(b.get('f1'))} | {_f(c.get('f1'))} | {_f(b.get('n_err_segments'), 0)} |"
        )
    return rows + [""]


def _fold_table(r: dict) -> list[str]:
    rows = [
        "## Folds (first seed)",
        "",
        "| fold | fit / val / test recordings | training (s) |",
        "|---|---|---|",
    ]
    first = next(iter(r["seeds"].values()))
    for f in first["folds"]:
        rows.append(
            f"| {f['name']} | {f['n_fit']} / {f['n_val']} / {f['n_test']} | {_f(f['train_s'], 1)} |"
        )
    return rows + [""]


# ---------------------------------------------------------------- results.json


def _mean_std(values: list) -> tuple[Any, Any]:
    """Mean and std over seeds of numbers (NaN-aware), or recurse into dicts."""
    if all(isinstance(v, dict) for v in values):
        keys = values[0].keys()
        pairs = {k: _mean_std([v.get(k, float("nan")) for v in values]) for k in keys}
        return {k: p[0] for k, p in pairs.items()}, {k: p[1] for k, p in pairs.items()}
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        a = np.asarray(values, float)
        if np.all(np.isnan(a)):
            return float("nan"), float("nan")
        std = float(np.nanstd(a, ddof=1)) if np.sum(np.isfinite(a)) > 1 else float("nan")
        return float(np.nanmean(a)), std
    return values[0], None


def aggregate(per_seed: dict[int, dict[str, Any]], protocol: dict[str, Any]) -> dict[str, Any]:
    """results.json: means over seeds in the stable keys, `<key>_std` beside them, and every
    seed's own results under "seeds"."""
    runs = list(per_seed.values())
    out: dict[str, Any] = {"setups": {}, "gesture": {}, "protocol": protocol}
    for s in runs[0]["setups"]:
        mean, std = _mean_std([r["setups"][s] for r in runs])
        out["setups"][s] = mean | {f"{k}_std": v for k, v in std.items() if not _nested(v)}
        out["setups"][s]["safety_std"] = std.get("safety")
    mean, std = _mean_std([r["gesture"] for r in runs])
    out["gesture"] = mean | {f"{k}_std": v for k, v in std.items() if not _nested(v)}
    out["gesture"]["raw_std"] = std["raw"]
    bmean, bstd = _mean_std([r["baselines"] for r in runs])
    out["baselines"] = bmean | {f"{k}_std": v for k, v in bstd.items()}
    out["sizes"] = runs[0]["sizes"]
    out["causal_bound"] = runs[0].get("causal_bound")  # the data's, the same for every seed
    out["test_sets"] = {}
    for name, first in runs[0].get("test_sets", {}).items():
        block = {"setups": {}, "causal_bound": first["causal_bound"]}
        block["n_test_recordings"] = first["n_test_recordings"]
        for s in first["setups"]:
            mean, std = _mean_std([r["test_sets"][name]["setups"][s] for r in runs])
            block["setups"][s] = mean | {"safety_std": std.get("safety")}
            block["setups"][s] |= {f"{k}_std": v for k, v in std.items() if not _nested(v)}
        out["test_sets"][name] = block
    out["seeds"] = {str(k): {"folds": v["folds"]} for k, v in per_seed.items()}
    for k, v in per_seed.items():
        out["seeds"][str(k)] |= {"setups": v["setups"], "gesture": v["gesture"]}
    return out


def _nested(v: Any) -> bool:
    return isinstance(v, dict)
