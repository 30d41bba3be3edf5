"""The twin checks the robot: its own Cartesian pose against the twin's FK, setpoints vs joints.

Pure functions and two envelope rules in the fit/stream style of DESIGN.md (constructor takes
configuration, `fit` learns attributes ending in `_`, `stream()` returns the per-stream state
whose `step` returns `Verdict`s):

- `fit_base_transform`: the fixed transform B with robot_pose ~= B . twin_pose, least squares
  over positions and orientations (closed form, Kabsch/SVD on one cross-covariance).
- `pose_check`: residual statistics of a fitted B (the `pose_check` block of the summary).
- `PoseConsistency` (rule `pose_consistency`): fires when the position or orientation residual
  rises above its fitted baseline (median over the fit window) by more than `jump_mm` /
  `jump_deg` for `hold` consecutive samples: an encoder fault, a slipped tool, a wrong tool.
- `TrackingError` (rule `tracking_error`, per joint): |setpoint_js - measured_js| above a
  bound for `hold` consecutive samples.
Defaults and their reasons are in docs/rosbag.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monitors.envelope.rules import Verdict
from twin.kinematics import rotation_angle
from twin.ros.bag_io import pair_nearest, take

ORIENTATION_WEIGHT_M = 0.05  # orientation counts like positions spread over 5 cm
POSE_JUMP_MM = 3.0
POSE_JUMP_DEG = 3.0
TRACKING_REVOLUTE_RAD = 0.1  # above the 0.06 rad seen in normal use on a real PSM2 bag
TRACKING_PRISMATIC_M = 0.005
HOLD_SAMPLES = 3


def fit_base_transform(
    twin_T: np.ndarray, robot_T: np.ndarray, weight_m: float = ORIENTATION_WEIGHT_M
) -> np.ndarray:
    """4x4 B minimising sum |B p_twin - p_robot|^2 + w^2 |R_B R_twin - R_robot|_F^2.

    Rows with non-finite values are left out. Closed form: the rotation maximises
    trace(R_B^T H) with H the position cross-covariance plus w^2 sum R_robot R_twin^T.
    """
    ok = np.isfinite(twin_T).all(axis=(1, 2)) & np.isfinite(robot_T).all(axis=(1, 2))
    if not ok.any():
        return np.eye(4)  # nothing to fit: pose_check then reports 0 samples
    A, Bp = twin_T[ok], robot_T[ok]
    x, y = A[:, :3, 3], Bp[:, :3, 3]
    xm, ym = x.mean(axis=0), y.mean(axis=0)
    H = (y - ym).T @ (x - xm) + weight_m**2 * np.einsum("nij,nkj->ik", Bp[:, :3, :3], A[:, :3, :3])
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    B = np.eye(4)
    B[:3, :3] = R
    B[:3, 3] = ym - R @ xm
    return B


def pose_residuals(
    base: np.ndarray, twin_T: np.ndarray, robot_T: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and orientation (rad) residual per sample of robot_T vs base . twin_T."""
    pred = base @ twin_T
    dp = np.linalg.norm(pred[:, :3, 3] - robot_T[:, :3, 3], axis=1)
    return dp, rotation_angle(pred[:, :3, :3], robot_T[:, :3, :3])


def best_pose_lag(
    t: np.ndarray,
    twin_T: np.ndarray,
    pose_t: np.ndarray,
    pose_T: np.ndarray,
    fit_seconds: float | None = None,
    lags: tuple[int, ...] = (-1, 0, 1),
) -> tuple[float, np.ndarray]:
    """The stamp offset between a pose topic and the joints, in whole periods, that makes the
    robot's poses fit the twin best; returns (lag in s, the poses paired at that lag).

    dVRK bags stamp joints and Cartesian poses in different cycles (about one period apart
    on a real PSM2 bag): pairing by the nearest stamp then compares a pose with the joints of
    the neighbouring cycle. Each lag is paired (nearest within one period), a base fitted on
    the pairs of the fit window (the first `fit_seconds`, None: all), and the lag with the
    smallest median position residual there wins (ties: no lag).
    """
    period = float(np.median(np.diff(t)))
    win = np.ones(len(t), bool) if fit_seconds is None else t - t[0] <= fit_seconds
    best = (np.inf, 0.0, None)
    for k in lags:
        paired = take(pose_T, pair_nearest(t + k * period, pose_t, period))
        if not np.isfinite(paired[win]).all(axis=(1, 2)).any():
            continue
        base = fit_base_transform(twin_T[win], paired[win])
        dp, _ = pose_residuals(base, twin_T[win], paired[win])
        score = _median(dp)
        if score < best[0] - 1e-12 or (score <= best[0] + 1e-12 and k == 0):
            best = (score, k * period, paired)
    if best[2] is None:
        return 0.0, take(pose_T, pair_nearest(t, pose_t, period))
    return best[1], best[2]


def pose_check(base: np.ndarray, twin_T: np.ndarray, robot_T: np.ndarray) -> dict:
    """{median_mm, p99_mm, max_mm, median_deg, max_deg, base_transform, samples}."""
    dp, da = pose_residuals(base, twin_T, robot_T)
    ok = np.isfinite(dp) & np.isfinite(da)
    dp, da = dp[ok] * 1e3, np.degrees(da[ok])
    if not ok.any():
        return {"samples": 0, "base_transform": base.tolist()}
    return {
        "median_mm": float(np.median(dp)),
        "p99_mm": float(np.percentile(dp, 99)),
        "max_mm": float(dp.max()),
        "median_deg": float(np.median(da)),
        "max_deg": float(da.max()),
        "base_transform": base.tolist(),
        "samples": int(ok.sum()),
    }


def _median(x: np.ndarray) -> float:
    """Median of the finite values (NaN when there are none, without numpy's warning)."""
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def held(over: np.ndarray, hold: int) -> np.ndarray:
    """Batch form of `_Hold`: True where `over` has been True for `hold` samples in a row."""
    over = np.asarray(over, dtype=bool)
    idx = np.arange(len(over)).reshape((-1,) + (1,) * (over.ndim - 1))
    last_false = np.maximum.accumulate(np.where(over, -1, idx), axis=0)
    return (idx - last_false) >= hold


class _Hold:
    """Counts consecutive violations: a rule fires after `hold` in a row (one glitch is not)."""

    def __init__(self, n: int, hold: int) -> None:
        self.hold = hold
        self.count = np.zeros(n, dtype=int)

    def update(self, over: np.ndarray) -> np.ndarray:
        self.count = np.where(over, self.count + 1, 0)
        return self.count >= self.hold


@dataclass
class PoseConsistency:
    """Rule `pose_consistency`: the robot's pose vs base . twin FK, a rise over the baseline."""

    jump_mm: float = POSE_JUMP_MM
    jump_deg: float = POSE_JUMP_DEG
    fit_seconds: float | None = 2.0  # None: fit on the whole recording (offline)
    hold: int = HOLD_SAMPLES
    weight_m: float = ORIENTATION_WEIGHT_M

    def fit(self, t: np.ndarray, twin_T: np.ndarray, robot_T: np.ndarray) -> PoseConsistency:
        """Fit the base transform and the residual baseline over the first `fit_seconds`."""
        t = np.asarray(t, dtype=float)
        win = np.ones(len(t), bool) if self.fit_seconds is None else t - t[0] <= self.fit_seconds
        self.base_transform_ = fit_base_transform(twin_T[win], robot_T[win], self.weight_m)
        dp, da = pose_residuals(self.base_transform_, twin_T[win], robot_T[win])
        self.baseline_mm_ = _median(dp) * 1e3
        self.baseline_deg_ = float(np.degrees(_median(da)))
        return self

    def stream(self, arm: str) -> _PoseStream:
        return _PoseStream(self, arm)

    def over(self, twin_T: np.ndarray, robot_T: np.ndarray) -> np.ndarray:
        """Per sample: is the residual above its baseline by more than a jump bound."""
        dp, da = pose_residuals(self.base_transform_, twin_T, robot_T)
        rise_mm, rise_deg = dp * 1e3 - self.baseline_mm_, np.degrees(da) - self.baseline_deg_
        with np.errstate(invalid="ignore"):
            return np.isfinite(rise_mm) & ((rise_mm > self.jump_mm) | (rise_deg > self.jump_deg))

    def run(self, arm: str, twin_T: np.ndarray, robot_T: np.ndarray) -> np.ndarray:
        """Fired flag per sample (the batch path; the same flags as stepping)."""
        return held(self.over(twin_T, robot_T), self.hold)


class _PoseStream:
    def __init__(self, rule: PoseConsistency, arm: str) -> None:
        self.rule, self.arm = rule, arm
        self._hold = _Hold(1, rule.hold)

    def step(self, twin_T: np.ndarray, robot_T: np.ndarray) -> list[Verdict]:
        """One sample (4x4 twin FK, 4x4 robot pose, NaN when none): one verdict."""
        r = self.rule
        dp, da = pose_residuals(r.base_transform_, twin_T[None], robot_T[None])
        rise_mm = float(dp[0] * 1e3 - r.baseline_mm_)
        rise_deg = float(np.degrees(da[0]) - r.baseline_deg_)
        fired = bool(self._hold.update(r.over(twin_T[None], robot_T[None]))[0])
        why = f"pose residual +{rise_mm:.2f} mm / +{rise_deg:.2f} deg over the fitted baseline"
        return [Verdict("pose_consistency", self.arm, rise_mm, r.jump_mm, fired, why)]


@dataclass
class TrackingError:
    """Rule `tracking_error` per joint: |setpoint - measured| above its bound, `hold` samples.

    `bounds`: one per joint; None gives the defaults by joint type (`fit(prismatic=...)`).
    """

    bounds: tuple[float, ...] | None = None
    hold: int = HOLD_SAMPLES

    def fit(self, joint_names: tuple[str, ...], prismatic: np.ndarray) -> TrackingError:
        """Set `bounds_` (per joint) for a robot whose joints are prismatic where marked."""
        prismatic = np.asarray(prismatic, dtype=bool)
        default = np.where(prismatic, TRACKING_PRISMATIC_M, TRACKING_REVOLUTE_RAD)
        self.bounds_ = default if self.bounds is None else np.asarray(self.bounds, dtype=float)
        if self.bounds_.shape != default.shape:
            raise ValueError(
                f"tracking_error: {len(self.bounds_)} bounds for {len(default)} joints"
            )
        self.joint_names_ = tuple(joint_names)
        return self

    def stream(self, arm: str) -> _TrackingStream:
        return _TrackingStream(self, arm)

    def over(self, measured: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        """[..., nq] |setpoint - measured| above the bound (no setpoint: False)."""
        err = np.abs(np.asarray(setpoint, float) - np.asarray(measured, float))
        return np.nan_to_num(err, nan=0.0) > self.bounds_

    def run(self, arm: str, measured: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        """[N, nq] fired flags (the batch path; the same flags as stepping)."""
        return held(self.over(measured, setpoint), self.hold)


class _TrackingStream:
    def __init__(self, rule: TrackingError, arm: str) -> None:
        self.rule, self.arm = rule, arm
        self._hold = _Hold(len(rule.bounds_), rule.hold)

    def step(self, measured: np.ndarray, setpoint: np.ndarray) -> list[Verdict]:
        """One sample: a verdict per joint (no setpoint: NaN value, never fires)."""
        err = np.abs(np.asarray(setpoint, float) - np.asarray(measured, float))
        fired = self._hold.update(self.rule.over(measured, setpoint))
        return [
            Verdict(
                "tracking_error",
                self.arm,
                float(e),
                float(b),
                bool(f),
                f"{name}: |setpoint - measured| {e:.4g} (bound {b:.4g})",
                item=name,
            )
            for name, e, b, f in zip(
                self.rule.joint_names_, err, self.rule.bounds_, fired, strict=True
            )
        ]


def tracking_summary(rule: TrackingError, arm: str, measured, setpoint, t) -> dict:
    """Per joint: max and p99 |error|, bound, samples fired and the first time it fired."""
    err = np.abs(np.asarray(setpoint) - np.asarray(measured))
    fired = rule.run(arm, measured, setpoint)
    out = {}
    for j, name in enumerate(rule.joint_names_):
        e = err[:, j][np.isfinite(err[:, j])]
        first = np.flatnonzero(fired[:, j])
        out[name] = {
            "max": float(e.max()) if e.size else None,
            "p99": float(np.percentile(e, 99)) if e.size else None,
            "bound": float(rule.bounds_[j]),
            "fired_samples": int(fired[:, j].sum()),
            "first_fired_t": float(t[first[0]]) if first.size else None,
        }
    return out
