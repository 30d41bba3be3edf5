"""Reconstruct the joints of every trial of a JIGSAWS task folder and print the summary tables.

Usage:
    .venv/bin/python benchmarks/reconstruct_jigsaws.py TASK_DIR [--json OUT.json] [--limit N]
        [--check-convention]

TASK_DIR is e.g. ../shared/data/jigsaws/Needle_Passing. Prints markdown tables (residuals and
joint-limit margins; identifiability sweep) as used in docs/reconstruction.md. `--json` writes
the per-arm summary numbers (never joint arrays: JIGSAWS-derived arrays stay out of the repo).
`--check-convention` also fits every arm with the stored rotation transposed and reports the
smallest margin of both readings (the row- vs column-major check). `--frame-checks` instead
only runs the data checks of the rotation convention (recorded angular velocity against
finite differences of R; the tool axes against the direction of motion) and exits.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from twin.jigsaws.reconstruct import COORDS, Reconstruction, reconstruct_arm, recorded_poses
from twin.jigsaws.task import read_trial
from twin.types import OMEGA, POS, ROT

JOINTS = ("yaw", "pitch", "ins", "roll", "w.pitch", "w.yaw")


def summarise(name: str, arm: str, rc: Reconstruction, seconds: float, kin: np.ndarray) -> dict:
    """The per-arm numbers of the tables."""
    idf = rc.identifiability
    off = np.asarray(rc.fit["base_offset_from_nominal"])
    rcm_to_tools = np.linalg.norm(recorded_poses(kin)[:, :3, 3] - rc.base[:3, 3], axis=1)
    j = rc.worst_joint
    return {
        "trial": name,
        "arm": arm,
        "frames": len(rc.q),
        "pos_median_mm": float(np.median(rc.position_residual) * 1e3),
        "pos_max_mm": float(rc.position_residual.max() * 1e3),
        "rot_median_deg": float(np.degrees(np.median(rc.orientation_residual))),
        "rot_max_deg": float(np.degrees(rc.orientation_residual.max())),
        "inside_limits_pct": 100.0 * rc.fraction_inside_limits,
        "worst_joint": JOINTS[j],
        "min_margin": float(rc.margin[j]),
        "min_margin_fraction": float(rc.margin_fraction[j]),
        "margin_fraction": rc.margin_fraction.tolist(),
        "jaw_outside_pct": 100.0 * float(np.mean((rc.jaw < -0.698132) | (rc.jaw > 1.39626))),
        "offset_from_nominal_cm": float(np.linalg.norm(off[:3]) * 100),
        "offset_from_nominal_deg": float(np.degrees(np.linalg.norm(off[3:]))),
        "rcm_distance_m": [float(rcm_to_tools.min()), float(rcm_to_tools.max())],
        "sweep": idf.summary() if idf is not None else None,
        "fit_rounds": len(rc.fit["rounds"]),
        "seconds": seconds,
    }


def _units(c: str) -> str:
    return "m" if c in ("x", "y", "z") else "rad"


def tables(rows: list[dict]) -> str:
    """Markdown: residuals/limits table, then the sweep table."""
    out = [
        "| trial | arm | frames | pos. res. median / max (mm) | orient. res. median / max (deg) "
        "| % frames in limits | smallest margin (joint: value, % of range) | base - nominal "
        "(cm, deg) | s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        unit = "mm" if r["worst_joint"] == "ins" else "deg"
        val = r["min_margin"] * 1e3 if unit == "mm" else np.degrees(r["min_margin"])
        out.append(
            f"| {r['trial'].split('_')[-1]} | {r['arm']} | {r['frames']} "
            f"| {r['pos_median_mm']:.1e} / {r['pos_max_mm']:.1e} "
            f"| {r['rot_median_deg']:.1e} / {r['rot_max_deg']:.1e} "
            f"| {r['inside_limits_pct']:.1f} "
            f"| {r['worst_joint']}: {val:.1f} {unit}, {100 * r['min_margin_fraction']:.1f}% "
            f"| {r['offset_from_nominal_cm']:.1f}, {r['offset_from_nominal_deg']:.1f} "
            f"| {r['seconds']:.1f} |"
        )
    out += [
        "",
        "Sweep of the base about the fitted one, +-2 cm along / +-10 deg about each base axis: "
        "rise of the data part of the objective at the sweep ends (mean of both ends, "
        "objective units; * = the data part rises at both ends at least as much as the "
        "prior part, i.e. the coordinate is pinned by the data criterion, not the nominal). "
        "Then the smallest joint-limit margin (% of range) at the sweep ends over all six "
        "coordinates (> 0: every fit frame is still inside its limits 2 cm / 10 deg away), "
        "and the largest IK position residual at any swept base.",
        "",
        "| trial | arm | " + " | ".join(COORDS) + " | margin at ends | max pose res. (mm) |",
        "|---|---|" + "---|" * (len(COORDS) + 2),
    ]
    for r in rows:
        sw = r["sweep"]
        cells = [
            f"{sw[c]['rise_data']:.4f}{'*' if sw[c]['pinned_by_data'] else ''}" for c in COORDS
        ]
        res = max(sw[c]["max_position_residual_m"] for c in COORDS) * 1e3
        ends = 100 * min(sw[c]["min_margin_at_ends"] for c in COORDS)
        out.append(
            f"| {r['trial'].split('_')[-1]} | {r['arm']} | "
            + " | ".join(cells)
            + f" | {ends:.1f}% | {res:.1e} |"
        )
    return "\n".join(out)


def aggregate(rows: list[dict]) -> str:
    """One paragraph of totals over all arms."""
    pos = max(r["pos_max_mm"] for r in rows)
    rot = max(r["rot_max_deg"] for r in rows)
    inside = min(r["inside_limits_pct"] for r in rows)
    margin = min(r["min_margin_fraction"] for r in rows)
    pinned = {c: sum(r["sweep"][c]["pinned_by_data"] for r in rows) for c in COORDS}
    feasible = {c: sum(r["sweep"][c]["min_margin_at_ends"] > 0 for r in rows) for c in COORDS}
    rises = {c: float(np.median([r["sweep"][c]["rise_data"] for r in rows])) for c in COORDS}
    prior = {c: float(np.median([r["sweep"][c]["rise_prior"] for r in rows])) for c in COORDS}
    lines = [
        f"arms: {len(rows)}; worst position residual {pos:.2e} mm, worst orientation residual "
        f"{rot:.2e} deg; smallest % frames inside limits {inside:.1f}; smallest margin "
        f"{100 * margin:.1f}% of a joint's range; total {sum(r['seconds'] for r in rows):.0f} s",
        "median data rise / median prior rise over the sweep, arms pinned by data, arms still "
        "inside the limits at both sweep ends:",
    ]
    for c in COORDS:
        lines.append(
            f"  {c}: {rises[c]:.4f} / {prior[c]:.4f}  pinned {pinned[c]}/{len(rows)}  "
            f"feasible at +-end {feasible[c]}/{len(rows)}"
        )
    return "\n".join(lines)


def transposed_margin(kin: np.ndarray, t: np.ndarray) -> float:
    """Smallest margin (fraction) when the stored rotation is read transposed."""
    flipped = kin.copy()
    flipped[:, ROT] = kin[:, ROT].reshape(-1, 3, 3).transpose(0, 2, 1).reshape(-1, 9)
    return reconstruct_arm(flipped, t, sweep=False).min_margin_fraction


def _vee(S: np.ndarray) -> np.ndarray:
    return 0.5 * np.stack(
        [S[:, 2, 1] - S[:, 1, 2], S[:, 0, 2] - S[:, 2, 0], S[:, 1, 0] - S[:, 0, 1]], 1
    )


def frame_checks(arms: list[np.ndarray], rate: float = 30.0) -> str:
    """Which reading of the stored rotation matches the recorded omega and the motion."""
    corr: dict[str, list[float]] = {}
    align: dict[str, list[float]] = {}
    for kin in arms:
        R = kin[:, ROT].reshape(-1, 3, 3)
        w = kin[:, OMEGA]
        for reading, RR in (("stored", R), ("transposed", R.transpose(0, 2, 1))):
            dR = np.gradient(RR, axis=0) * rate
            for frame, ww in (
                ("spatial", _vee(dR @ RR.transpose(0, 2, 1))),
                ("body", _vee(RR.transpose(0, 2, 1) @ dR)),
            ):
                c = np.mean([np.corrcoef(w[:, i], ww[:, i])[0, 1] for i in range(3)])
                corr.setdefault(f"{reading} R, {frame} omega", []).append(float(c))
        v = np.gradient(kin[:, POS], axis=0) * rate
        speed = np.linalg.norm(v, axis=1)
        moving = speed > 0.01
        u = v[moving] / speed[moving, None]
        for i in range(3):
            for name, axis in (("column", R[moving][:, :, i]), ("row", R[moving][:, i, :])):
                cos = float(np.mean(np.abs(np.sum(axis * u, axis=1))))
                align.setdefault(f"{name} {i + 1}", []).append(cos)
    lines = ["correlation of recorded omega with finite-difference omega (mean, min, max):"]
    lines += [
        f"  {k}: {np.mean(v):+.3f} ({np.min(v):+.3f} .. {np.max(v):+.3f})" for k, v in corr.items()
    ]
    lines.append("mean |cos(velocity, axis)| at speed > 1 cm/s (0.5 = no relation):")
    lines += [f"  {k}: {np.mean(v):.3f}" for k, v in sorted(align.items())]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task_dir", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--limit", type=int, default=0, help="only the first N trials")
    ap.add_argument("--check-convention", action="store_true")
    ap.add_argument("--frame-checks", action="store_true")
    args = ap.parse_args(argv)
    files = sorted((args.task_dir / "kinematics" / "AllGestures").glob("*.txt*"))
    if not files:
        print(f"no kinematics files under {args.task_dir}/kinematics/AllGestures", file=sys.stderr)
        return 2
    files = files[: args.limit] if args.limit else files
    if args.frame_checks:
        arms = [k for p in files for k in read_trial(p).kinematics.arms.values()]
        print(f"{len(arms)} arms\n" + frame_checks(arms))
        return 0
    rows, conv = [], []
    for path in files:
        trial = read_trial(path)
        for arm, kin in trial.kinematics.arms.items():
            t0 = time.perf_counter()
            rc = reconstruct_arm(kin, trial.kinematics.t)
            rows.append(summarise(trial.name, arm, rc, time.perf_counter() - t0, kin))
            if args.check_convention:
                flipped = transposed_margin(kin, trial.kinematics.t)
                conv.append((trial.name, arm, rc.min_margin_fraction, flipped))
            r = rows[-1]
            print(
                f"{trial.name} {arm}: pos max {r['pos_max_mm']:.1e} mm, rot max "
                f"{r['rot_max_deg']:.1e} deg, in limits {r['inside_limits_pct']:.1f}%, "
                f"margin {100 * r['min_margin_fraction']:.1f}% ({r['worst_joint']}), "
                f"{r['seconds']:.1f} s",
                file=sys.stderr,
                flush=True,
            )
    print(tables(rows))
    print()
    print(aggregate(rows))
    if conv:
        print("\n| trial | arm | margin, R as stored | margin, R transposed |\n|---|---|---|---|")
        for name, arm, a, b in conv:
            print(f"| {name.split('_')[-1]} | {arm} | {100 * a:.1f}% | {100 * b:.1f}% |")
    if args.json:
        args.json.write_text(json.dumps({"arms": rows, "convention": conv}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
