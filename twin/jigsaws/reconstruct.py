"""Joint reconstruction: recorded tool poses (JIGSAWS) -> a joint stream that drives the twin.

JIGSAWS records each PSM's tool-tip pose in the research API's frame, never the joints. The
arm's base (its remote centre of motion, RCM) sits at an unknown pose in that frame, constant
within a trial. A 6-joint PSM reaches nearly any nearby pose from nearly any nearby base, so
the pose residual does not pin the base; what does is the joint limits, smooth joint motion
and a nominal set-up. The method (docs/reconstruction.md has the long form):

1. Nominal base: the arm in its mid-range configuration (insertion 0.12 m, every other joint
   at the middle of its range = 0) holds the trial's mean tool pose (chordal mean rotation,
   mean position): B_nom = T_mean * T_tool(q_mid)^-1. That puts the RCM ~0.11 m behind the
   workspace centre along the mean approach axis, shaft pointing into the workspace.
2. Base fit (casadi + ipopt; twin/jigsaws/reconstruct_fit.py): decision variables are the base (3
   translations + 3 Euler angles relative to the nominal, in the nominal base frame), the
   joints of sampled frame pairs (k, k+1), each joint's smallest normalised limit margin m_j
   and the overall one m. Constraints: the casadi modified-DH FK (built from robots.dh rows)
   puts the tool at each recorded pose; every joint of every sampled frame keeps at least m_j
   of its range from either limit, m <= m_j. Objective: -m - w_j * mean_j m_j (largest
   margins) + w_s * mean squared normalised joint speed over the pairs (smoothest motion)
   + w_r * distance from the nominal (|dp|^2/sp^2 + |euler|^2/sr^2).
3. IK every frame with the fitted base (twin.ik, warm-started frame to frame, on a copy of the
   robot with widened limits so that a frame the limits cannot hold shows up as a limit
   violation, not as a pose residual). The fit's worst-frame slots are refilled with the
   frames of smallest margin at the new base and the fit repeats, until no frame is below
   the fitted margin (at most `rounds`; the round with the best whole-trial margin is kept).
4. Identifiability: the objective (joints re-solved by IK) over a sweep of the base +-2 cm
   along each base axis and +-10 deg about each, split into its data part (margin, smoothness)
   and its prior part (distance from the nominal).

Rotations are taken as the Kinematics type stores them (ROT row-major, columns = tool axes in
the recording frame); docs/reconstruction.md records how that was checked on JIGSAWS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

import robots
from robots.dh import ARMS
from robots.errors import InputError
from twin.ik import IK
from twin.jigsaws.reconstruct_fit import FitProblem, Settings, casadi_fk, fit_base, limit_margins
from twin.types import GRIP, N_KIN, POS, ROT, ArmJoints, Kinematics, Trajectory

__all__ = [
    "COORDS",
    "Identifiability",
    "Reconstruction",
    "ReconstructionError",
    "Settings",
    "casadi_fk",
    "euler_matrix",
    "euler_of",
    "mean_pose",
    "mid_configuration",
    "nominal_base",
    "perturb",
    "reconstruct_arm",
    "reconstruct_trial",
    "recorded_poses",
    "to_trajectory",
]

COORDS = ("x", "y", "z", "rx", "ry", "rz")


class ReconstructionError(InputError):
    """Input the reconstruction cannot use (shape, non-finite values, not a rotation, time)."""


@dataclass(frozen=True)
class Identifiability:
    """The fit objective over a sweep of the base about the fitted one, per base coordinate.

    Coordinates are translations x, y, z (m) along, and rotations rx, ry, rz (rad) about,
    the fitted base's own axes (z = RCM axis, opposite to the shaft at the mid configuration).
    Arrays are [6, S] over the sweep offsets `offsets` [6, S].
    """

    offsets: np.ndarray
    objective: np.ndarray
    data_term: np.ndarray  # -margin - w_j * mean per-joint margin + w_s * smoothness
    prior_term: np.ndarray
    min_margin: np.ndarray  # smallest normalised margin over the fit frames
    max_position_residual: np.ndarray  # m, IK pose residual at each swept base
    rise: np.ndarray  # [6] mean over +-end of objective(end) - objective(0)
    rise_data: np.ndarray  # [6] same for the data term
    rise_prior: np.ndarray  # [6] same for the prior term
    curvature: np.ndarray  # [6] 2 * rise / h^2 (objective units per m^2 or rad^2)

    @property
    def pinned_by_data(self) -> np.ndarray:
        """[6] bool: the data term rises at both sweep ends at least as much as the prior."""
        d = self.data_term[:, [0, -1]] - self.data_term[:, [self.offsets.shape[1] // 2]]
        p = self.prior_term[:, [0, -1]] - self.prior_term[:, [self.offsets.shape[1] // 2]]
        return np.all((d > 0) & (d >= p), axis=1)

    def summary(self) -> dict[str, Any]:
        return {
            c: {
                "rise": float(self.rise[i]),
                "rise_data": float(self.rise_data[i]),
                "rise_prior": float(self.rise_prior[i]),
                "curvature": float(self.curvature[i]),
                "pinned_by_data": bool(self.pinned_by_data[i]),
                "max_position_residual_m": float(self.max_position_residual[i].max()),
                "min_margin_at_ends": float(self.min_margin[i, [0, -1]].min()),
            }
            for i, c in enumerate(COORDS)
        }


@dataclass(frozen=True)
class Reconstruction:
    """One arm's reconstructed joint stream and how well it explains the recording."""

    robot: str
    base: np.ndarray  # 4x4 RCM pose in the recording frame
    nominal: np.ndarray  # 4x4 nominal base the fit started from and was pulled towards
    q: np.ndarray  # [N, nq]
    jaw: np.ndarray  # [N] the recorded grasper angle
    position_residual: np.ndarray  # [N] m
    orientation_residual: np.ndarray  # [N] rad
    inside_limits: np.ndarray  # [N] bool
    margin: np.ndarray  # [nq] smallest distance to a limit over the trial (joint units)
    margin_fraction: np.ndarray  # [nq] the same as a fraction of each joint's range
    identifiability: Identifiability | None
    fit: dict[str, Any] = field(default_factory=dict)

    @property
    def fraction_inside_limits(self) -> float:
        return float(np.mean(self.inside_limits))

    @property
    def min_margin_fraction(self) -> float:
        return float(self.margin_fraction.min())

    @property
    def worst_joint(self) -> int:
        return int(np.argmin(self.margin_fraction))

    def arm_joints(self) -> ArmJoints:
        return ArmJoints(self.robot, self.q, self.jaw)


# ---------------------------------------------------------------- input checks


def _check_input(kin_arm: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[N, 19] poses and [N] times as float arrays, or a ReconstructionError naming the row."""
    k = np.asarray(kin_arm, dtype=float)
    t = np.asarray(t, dtype=float)
    if k.ndim != 2 or k.shape[1] != N_KIN:
        raise ReconstructionError(f"kinematics must be [N, {N_KIN}], got {k.shape}")
    if t.shape != (k.shape[0],):
        raise ReconstructionError(f"t has shape {t.shape}, expected ({k.shape[0]},)")
    if k.shape[0] < 3:
        raise ReconstructionError(f"need at least 3 frames, got {k.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(k[:, : GRIP + 1]).all(axis=1) | ~np.isfinite(t))
    if bad.size:
        raise ReconstructionError(f"frame {bad[0]}: non-finite pose, grasper or time")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise ReconstructionError(f"frame {i}: time {t[i]} does not increase")
    R = k[:, ROT].reshape(-1, 3, 3)
    err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > 1e-2) | (det < 0))
    if bad.size:
        raise ReconstructionError(
            f"frame {bad[0]}: rotation is not a rotation matrix (|RR^T - I| = {err[bad[0]]:.3g})"
        )
    return k, t


def recorded_poses(kin_arm: np.ndarray) -> np.ndarray:
    """[N, 4, 4] recorded tool poses, rotations projected onto SO(3) (the data's are ~1e-6 off)."""
    R = kin_arm[:, ROT].reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(R)
    T = np.broadcast_to(np.eye(4), (len(kin_arm), 4, 4)).copy()
    T[:, :3, :3] = U @ Vt
    T[:, :3, 3] = kin_arm[:, POS]
    return T


# ---------------------------------------------------------------- geometry helpers


def euler_matrix(e: np.ndarray) -> np.ndarray:
    """Rz(e2) Ry(e1) Rx(e0)."""
    cx, cy, cz = np.cos(e)
    sx, sy, sz = np.sin(e)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def euler_of(R: np.ndarray) -> np.ndarray:
    """Inverse of `euler_matrix` (away from |e1| = 90 deg)."""
    return np.array(
        [
            np.arctan2(R[2, 1], R[2, 2]),
            -np.arcsin(np.clip(R[2, 0], -1, 1)),
            np.arctan2(R[1, 0], R[0, 0]),
        ]
    )


def perturb(base: np.ndarray, b: np.ndarray) -> np.ndarray:
    """base * Trans(b[:3]) * Rot(euler b[3:]): a base moved in its own frame."""
    D = np.eye(4)
    D[:3, :3] = euler_matrix(np.asarray(b[3:], dtype=float))
    D[:3, 3] = b[:3]
    return base @ D


def mean_pose(T: np.ndarray) -> np.ndarray:
    """Mean position and chordal mean rotation (SVD projection of the mean matrix)."""
    U, _, Vt = np.linalg.svd(T[:, :3, :3].mean(axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:, :3, 3].mean(axis=0)
    return out


def mid_configuration(robot: robots.Robot) -> np.ndarray:
    """The middle of every joint's range (PSM: insertion 0.12 m, everything else 0)."""
    return 0.5 * (robot.lower + robot.upper)


def nominal_base(poses: np.ndarray, robot: robots.Robot) -> np.ndarray:
    """B_nom = T_mean * T_tool(q_mid)^-1: the mid-range arm holds the trial's mean tool pose."""
    return mean_pose(poses) @ np.linalg.inv(robot.tool_pose(mid_configuration(robot)))


# ---------------------------------------------------------------- objective pieces (numpy)


def _smoothness(Q0: np.ndarray, Q1: np.ndarray, dt: np.ndarray, rng: np.ndarray) -> float:
    """Mean over pairs of the squared normalised joint speed, summed over joints (1/s^2)."""
    v = (Q1 - Q0) / rng / dt[:, None]
    return float(np.mean(np.sum(v**2, axis=1)))


def _prior(base: np.ndarray, nominal: np.ndarray, s: Settings) -> float:
    D = np.linalg.inv(nominal) @ base
    return float(
        np.sum(D[:3, 3] ** 2) / s.sigma_position**2
        + np.sum(euler_of(D[:3, :3]) ** 2) / s.sigma_rotation**2
    )


def _relaxed(robot: robots.Robot) -> robots.Robot:
    """The same robot with limits widened by half a range, so IK can report violations."""
    rng = robot.upper - robot.lower
    return replace(robot, lower=robot.lower - 0.5 * rng, upper=robot.upper + 0.5 * rng)


def _ik_all(
    robot: robots.Robot, base: np.ndarray, poses: np.ndarray, q0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warm-started IK of every frame in the base frame: Q, position and rotation residuals."""
    targets = np.linalg.inv(base) @ poses
    Q, res = IK(_relaxed(robot)).track(targets, q0)
    return (
        Q,
        np.array([r.position_error for r in res]),
        np.array([r.rotation_error for r in res]),
    )


def _ik_frames(
    robot: robots.Robot, base: np.ndarray, poses: np.ndarray, Q0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """IK of scattered frames, each warm-started from its own Q0 row: Q, position residual."""
    ik = IK(_relaxed(robot))
    targets = np.linalg.inv(base) @ poses
    out = np.empty_like(Q0)
    err = np.empty(len(Q0))
    for i, (T, q0) in enumerate(zip(targets, Q0, strict=True)):
        r = ik.solve(T, q0)
        out[i], err[i] = r.q, r.position_error
    return out, err


def _pick_starts(n: int, k: int) -> np.ndarray:
    """k pair starts spread evenly over frames 0..n-2 (always including frame 0)."""
    return np.unique(np.linspace(0, n - 2, min(k, n - 1)).round().astype(int))


def _worst_starts(margin: np.ndarray, have: np.ndarray, k: int) -> np.ndarray:
    """k pair starts (not in `have`) at the frames with the smallest margin, spread apart."""
    pair_margin = np.minimum(margin[:-1], margin[1:])  # pair s = frames (s, s + 1)
    order = np.argsort(pair_margin)
    taken = np.zeros(len(pair_margin), bool)
    taken[have] = True
    out: list[int] = []
    for s in order:
        if len(out) >= k:
            break
        if not taken[s]:
            out.append(int(s))
            taken[max(0, s - 3) : s + 4] = True  # spread the picks out
    return np.array(sorted(out), dtype=int)


# ---------------------------------------------------------------- identifiability sweep


def _sweep(
    pb: FitProblem, base: np.ndarray, starts: np.ndarray, Qfit: np.ndarray
) -> Identifiability:
    """Objective at bases moved along/about each of the base's own axes (joints by IK)."""
    s, r = pb.settings, pb.robot
    lo, hi = r.lower, r.upper
    rng = hi - lo
    frames = np.concatenate([starts, starts + 1])
    n = len(starts)
    dt = pb.t[starts + 1] - pb.t[starts]
    half = np.array([s.sweep_position] * 3 + [s.sweep_rotation] * 3)
    unit = np.linspace(-1.0, 1.0, s.sweep_points)
    shape = (6, len(unit))
    obj, data, prior, mm, res = (np.empty(shape) for _ in range(5))
    for c in range(6):
        for j, u in enumerate(unit):
            b = np.zeros(6)
            b[c] = u * half[c]
            B = perturb(base, b)
            Q, err = _ik_frames(r, B, pb.poses[frames], Qfit)
            mj = limit_margins(Q, lo, hi).min(axis=0)
            margin = float(mj.min())
            smooth = _smoothness(Q[:n], Q[n:], dt, rng)
            data[c, j] = -margin - s.w_joint * float(mj.mean()) + s.w_smooth * smooth
            prior[c, j] = s.w_prior * _prior(B, pb.nominal, s)
            obj[c, j], mm[c, j], res[c, j] = data[c, j] + prior[c, j], margin, err.max()
    mid = len(unit) // 2

    def rise(a: np.ndarray) -> np.ndarray:
        return 0.5 * (a[:, 0] + a[:, -1]) - a[:, mid]

    return Identifiability(
        offsets=unit[None, :] * half[:, None],
        objective=obj,
        data_term=data,
        prior_term=prior,
        min_margin=mm,
        max_position_residual=res,
        rise=rise(obj),
        rise_data=rise(data),
        rise_prior=rise(prior),
        curvature=2.0 * rise(obj) / half**2,
    )


# ---------------------------------------------------------------- public API


def reconstruct_arm(
    kin_arm: np.ndarray,
    t: np.ndarray,
    robot: str = "dvrk_psm",
    nominal: np.ndarray | None = None,
    settings: Settings | None = None,
    sweep: bool = True,
) -> Reconstruction:
    """Base pose and joint stream of one arm from its recorded [N, 19] kinematics.

    `nominal` (4x4 RCM pose in the recording frame) overrides the data-derived nominal
    set-up; `sweep=False` skips the identifiability sweep (it costs ~6*9 IK passes over the
    fit frames).
    """
    s = settings or Settings()
    k, t = _check_input(kin_arm, t)
    if robot not in ARMS:
        raise ReconstructionError(f"no DH table for robot {robot!r} (have {sorted(ARMS)})")
    r = robots.load(robot)
    poses = recorded_poses(k)
    nom = nominal_base(poses, r) if nominal is None else np.asarray(nominal, dtype=float)
    if nom.shape != (4, 4) or not np.isfinite(nom).all():
        raise ReconstructionError(f"nominal base must be a finite 4x4, got {nom.shape}")
    pb = FitProblem(r, ARMS[robot], poses, t, nom, s)
    t0 = time.perf_counter()
    Q_all, pos_res, rot_res = _ik_all(r, nom, poses, mid_configuration(r))
    frame_margin = limit_margins(Q_all, r.lower, r.upper).min(axis=1)
    starts = _pick_starts(len(k), s.n_pairs - s.n_worst)
    starts = np.union1d(starts, _worst_starts(frame_margin, starts, s.n_worst))
    b = np.zeros(6)
    rounds, best = [], None
    for _ in range(s.rounds):
        Q0 = Q_all[np.concatenate([starts, starts + 1])]
        b_new, Qfit, m, info = fit_base(pb, starts, Q0, b)
        base = perturb(nom, b_new)
        Q_new, pr, rr = _ik_all(r, base, poses, Qfit[0])
        frame_margin = limit_margins(Q_new, r.lower, r.upper).min(axis=1)
        trial_margin = float(frame_margin.min())
        rounds.append({**info, "fit_margin": m, "trial_margin": trial_margin})
        if best is None or trial_margin > best[0]:  # the next round starts from the best
            best = (trial_margin, base, starts, Q_new, pr, rr)
            b, Q_all = b_new, Q_new
        if trial_margin >= m - 1e-4:  # no frame outside the fit set is more critical
            break
        # Keep every frame that was critical so far and add the worst at the new base.
        starts = np.union1d(starts, _worst_starts(frame_margin, starts, s.add_per_round))
    _, base, starts, Q_all, pos_res, rot_res = best
    fit_time = time.perf_counter() - t0
    margin_abs = np.minimum(Q_all - r.lower, r.upper - Q_all).min(axis=0)
    ident = _sweep(pb, base, starts, Q_all[np.concatenate([starts, starts + 1])]) if sweep else None
    return Reconstruction(
        robot=robot,
        base=base,
        nominal=nom,
        q=Q_all,
        jaw=k[:, GRIP].copy(),
        position_residual=pos_res,
        orientation_residual=rot_res,
        inside_limits=np.all((Q_all >= r.lower) & (Q_all <= r.upper), axis=1),
        margin=margin_abs,
        margin_fraction=margin_abs / (r.upper - r.lower),
        identifiability=ident,
        fit={
            "rounds": rounds,
            "n_fit_pairs": int(len(starts)),
            "base_offset_from_nominal": b.tolist(),
            "seconds": fit_time,
        },
    )


def reconstruct_trial(
    kinematics: Kinematics, robot: str = "dvrk_psm", **kwargs: Any
) -> dict[str, Reconstruction]:
    """`reconstruct_arm` for every arm of a Kinematics (JIGSAWS: "left", "right")."""
    return {
        arm: reconstruct_arm(k, kinematics.t, robot=robot, **kwargs)
        for arm, k in kinematics.arms.items()
    }


def to_trajectory(
    kinematics: Kinematics,
    recon: dict[str, Reconstruction],
    meta: dict[str, Any] | None = None,
    **labels: Any,
) -> Trajectory:
    """A Trajectory (arms as reconstructed, q and the recorded jaw) on the recording's times.

    The bases go into meta["base_pose"] (per arm, 4x4 nested lists, the RCM in the recording
    frame), so the twin's base-frame output can be mapped back onto the recording.
    """
    info = dict(meta or {})
    info["base_pose"] = {arm: rc.base.tolist() for arm, rc in recon.items()}
    info.setdefault("robot", next(iter(recon.values())).robot if recon else "")
    arms = {arm: rc.arm_joints() for arm, rc in recon.items()}
    return Trajectory(np.asarray(kinematics.t, dtype=float), arms, meta=info, **labels)
