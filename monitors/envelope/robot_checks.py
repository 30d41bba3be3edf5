"""The twin checks the robot: its own Cartesian pose against the twin's FK, setpoints vs joints.

Pure functions and two rules in the fit/run style of DESIGN.md (constructor takes
configuration, `fit` learns attributes ending in `_`, `run` gives the fired flags):

- `fit_base_transform`: the fixed transform B with robot_pose ~= B . twin_pose, least squares
  over positions and orientations (closed form, Kabsch/SVD on one cross-covariance).
- `pose_check`: residual statistics of a fitted B (the `pose_check` block of the summary).
- `PoseConsistency` (rule `pose_consistency`): fires when the position or orientation residual
  rises above its fitted baseline (median over the fit window) by more than `jump_mm` /
  `jump_deg` for `hold` consecutive samples: an encoder fault, a slipped tool, a wrong tool.
- `TrackingError` (rule `tracking_error`, per joint): |setpoint_js - measured_js| above a
  bound for `hold` consecutive samples.
Both hold through `held_min`, the rule the envelope's rows use too (robot_rows.py streams it),
so the bag importer's summary and the monitor's alarms fire on the same samples.
Defaults and their reasons are in docs/rosbag.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def held_min(x: np.ndarray, hold: int) -> np.ndarray:
    """Per row the minimum of it and the hold-1 rows before (NaN for the first hold-1 rows or
    when one of them is NaN): `held_min(x) > bound` holds exactly where the bound was exceeded
    `hold` samples in a row (one glitch is not an alarm; a missing sample breaks the run).
    The one hold rule of the robot checks: the importer's summary and the envelope's rows."""
    out = np.full(np.shape(x), np.nan)
    if len(x) >= hold:
        win = np.lib.stride_tricks.sliding_window_view(np.asarray(x, float), hold, axis=0)
        out[hold - 1 :] = win.min(axis=-1)
    return out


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

    @property
    def bounds(self) -> np.ndarray:
        """[2] the bounds of the two rises: mm and deg."""
        return np.array([self.jump_mm, self.jump_deg])

    def rises(self, twin_T: np.ndarray, robot_T: np.ndarray) -> np.ndarray:
        """[n, 2] the position (mm) and orientation (deg) residual over the fitted baseline."""
        dp, da = pose_residuals(self.base_transform_, twin_T, robot_T)
        return np.stack([dp * 1e3 - self.baseline_mm_, np.degrees(da) - self.baseline_deg_], 1)

    def run(self, arm: str, twin_T: np.ndarray, robot_T: np.ndarray) -> np.ndarray:
        """Fired flag per sample: a rise above its bound `hold` samples in a row."""
        with np.errstate(invalid="ignore"):
            return (held_min(self.rises(twin_T, robot_T), self.hold) > self.bounds).any(axis=1)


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

    def errors(self, measured: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        """[..., nq] |setpoint - measured| (NaN where there is no setpoint)."""
        return np.abs(np.asarray(setpoint, float) - np.asarray(measured, float))

    def run(self, arm: str, measured: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        """[N, nq] fired flags: an error above its bound `hold` samples in a row."""
        with np.errstate(invalid="ignore"):
            return held_min(self.errors(measured, setpoint), self.hold) > self.bounds_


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
