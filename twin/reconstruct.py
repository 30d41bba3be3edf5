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
2. Base fit (casadi + ipopt): decision variables are the base (3 translations + 3 Euler
   angles relative to the nominal, in the nominal base frame), the joints of sampled frame
   pairs (k, k+1), each joint's smallest normalised limit margin m_j and the overall one m.
   Constraints: the casadi modified-DH FK (built from robots.dh rows) puts the tool at each
   recorded pose; every joint of every sampled frame keeps at least m_j of its range from
   either limit, m <= m_j. Objective: -m - w_j * mean_j m_j (largest margins)
   + w_s * mean squared normalised joint speed over the pairs (smoothest motion)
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

import casadi as ca
import numpy as np

import robots
from robots.dh import ARMS, ArmSpec
from robots.errors import InputError
from twin.ik import IK
from twin.types import GRIP, N_KIN, POS, ROT, ArmJoints, Kinematics, Trajectory

COORDS = ("x", "y", "z", "rx", "ry", "rz")


class ReconstructionError(InputError):
    """Input the reconstruction cannot use (shape, non-finite values, not a rotation, time)."""


@dataclass(frozen=True)
class Settings:
    """Weights and sizes of the base fit (defaults are the documented ones)."""

    n_pairs: int = 120  # frame pairs (k, k+1) in the fit: evenly spread + the worst frames
    n_worst: int = 30  # of which this many are the frames with the smallest margin
    w_joint: float = 1.0  # weight of the mean per-joint margin (beside the overall smallest)
    w_smooth: float = 1.0  # weight of the mean squared normalised joint speed (1/s^2)
    w_prior: float = 0.01  # weight of the distance from the nominal base
    sigma_position: float = 0.05  # m: a nominal-distance unit
    sigma_rotation: float = np.radians(20.0)  # rad
    rounds: int = 6  # active-set rounds (add the worst frames, refit)
    add_per_round: int = 24
    max_offset_position: float = 0.15  # m: bounds on the base's offset from the nominal
    max_offset_rotation: float = 1.2  # rad, per Euler angle
    ipopt_max_seconds: float = 30.0
    sweep_position: float = 0.02  # m, identifiability sweep half-width
    sweep_rotation: float = np.radians(10.0)  # rad
    sweep_points: int = 9
    ipopt_max_iter: int = 300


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


# ---------------------------------------------------------------- casadi DH forward kinematics


def _dh_cs(alpha: float, a: float, theta, d) -> ca.SX:
    """RotX(alpha) TransX(a) RotZ(theta) TransZ(d) as a casadi 4x4 (robots.dh.dh_transform)."""
    cal, sal = np.cos(alpha), np.sin(alpha)
    ct, st = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(
        ca.horzcat(ct, -st, 0, a),
        ca.horzcat(st * cal, ct * cal, -sal, -sal * d),
        ca.horzcat(st * sal, ct * sal, cal, cal * d),
        ca.horzcat(0, 0, 0, 1),
    )


def _euler_cs(e) -> ca.SX:
    cx, cy, cz = ca.cos(e[0]), ca.cos(e[1]), ca.cos(e[2])
    sx, sy, sz = ca.sin(e[0]), ca.sin(e[1]), ca.sin(e[2])
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cx, -sx), ca.horzcat(0, sx, cx))
    Ry = ca.vertcat(ca.horzcat(cy, 0, sy), ca.horzcat(0, 1, 0), ca.horzcat(-sy, 0, cy))
    Rz = ca.vertcat(ca.horzcat(cz, -sz, 0), ca.horzcat(sz, cz, 0), ca.horzcat(0, 0, 1))
    return Rz @ Ry @ Rx


def casadi_fk(spec: ArmSpec) -> ca.Function:
    """fk(ref 4x4, b 6, q nq) -> tool pose 4x4 = ref * Trans(b[:3]) Rot(b[3:]) * DH chain * tooltip.

    Built from the arm's modified-DH rows (robots.dh), not from the URDF, so the tests can
    check the two against each other.
    """
    ref = ca.SX.sym("ref", 4, 4)
    b = ca.SX.sym("b", 6)
    q = ca.SX.sym("q", len(spec.rows))
    D = ca.vertcat(ca.horzcat(_euler_cs(b[3:]), b[:3]), ca.horzcat(0, 0, 0, 1))
    T = ref @ D
    for i, row in enumerate(spec.rows):
        if row.kind == "R":
            T = T @ _dh_cs(row.alpha, row.a, row.theta_const + q[i], row.d_const)
        else:
            T = T @ _dh_cs(row.alpha, row.a, row.theta_const, row.d_const + q[i])
    tip = np.eye(4)
    tip[:3, :3] = spec.tooltip_rotation
    return ca.Function("fk", [ref, b, q], [T @ ca.DM(tip)], ["ref", "b", "q"], ["T"])


# ---------------------------------------------------------------- objective pieces (numpy)


def _margins(Q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """[N, nq] normalised distance to the nearer limit (negative outside)."""
    return np.minimum(Q - lo, hi - Q) / (hi - lo)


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


# ---------------------------------------------------------------- the base fit


@dataclass
class _Problem:
    """What the fit needs: robot, poses, the nominal and the settings."""

    robot: robots.Robot
    spec: ArmSpec
    poses: np.ndarray
    t: np.ndarray
    nominal: np.ndarray
    settings: Settings


_POS_SCALE = 0.01  # m: pose constraints in cm keep ipopt well scaled
_SOLVERS: dict[tuple, tuple[ca.Function, int]] = {}


def _solver(spec: ArmSpec, lo: np.ndarray, hi: np.ndarray, n: int, s: Settings) -> ca.Function:
    """The ipopt problem for n frame pairs, cached: poses, dt and the nominal are parameters.

    x = [b (6), m, m_j (nq), Q (nq x 2n, column k = frame k)]; p = [nominal (16), poses
    (2n x 12: R row-major, then p), dt (n)]. Building the derivatives costs ~2 s; solving ~0.3 s.
    """
    key = (spec.name, n, s.w_smooth, s.w_prior, s.w_joint, s.sigma_position, s.sigma_rotation)
    key += (s.ipopt_max_iter, s.ipopt_max_seconds)
    if key in _SOLVERS:
        return _SOLVERS[key]
    fk = casadi_fk(spec)
    nq, K = len(spec.rows), 2 * n
    rng = hi - lo
    b, m, mj = ca.SX.sym("b", 6), ca.SX.sym("m"), ca.SX.sym("mj", nq)
    Q = ca.SX.sym("Q", nq, K)
    ref = ca.reshape(ca.SX.sym("ref", 16), 4, 4)
    P = ca.SX.sym("P", 12, K)
    dt = ca.SX.sym("dt", n)
    g_eq, g_in = [], []
    for k in range(K):
        T = fk(ref, b, Q[:, k])
        Rk = ca.reshape(P[:9, k], 3, 3).T  # row-major -> matrix
        g_eq.append((T[:3, 3] - P[9:, k]) / _POS_SCALE)
        S = Rk.T @ T[:3, :3]
        g_eq.append(0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]))
        g_in.append((Q[:, k] - lo) / rng - mj)
        g_in.append((hi - Q[:, k]) / rng - mj)
    g_in.append(mj - m)
    V = (Q[:, n:] - Q[:, :n]) / ca.repmat(ca.DM(rng), 1, n) / ca.repmat(dt.T, nq, 1)
    smooth = ca.sum1(ca.sum2(V**2)) / n
    prior = ca.sumsqr(b[:3]) / s.sigma_position**2 + ca.sumsqr(b[3:]) / s.sigma_rotation**2
    f = -m - s.w_joint * ca.sum1(mj) / nq + s.w_smooth * smooth + s.w_prior * prior
    nlp = {
        "x": ca.vertcat(b, m, mj, ca.vec(Q)),
        "p": ca.vertcat(ca.vec(ref), ca.vec(P), dt),
        "f": f,
        "g": ca.vertcat(*g_eq, *g_in),
    }
    opts = {
        "print_time": False,
        "ipopt": {
            "print_level": 0,
            "sb": "yes",
            "max_iter": s.ipopt_max_iter,
            "max_cpu_time": s.ipopt_max_seconds,
            "tol": 1e-9,
        },
    }
    _SOLVERS[key] = ca.nlpsol("base_fit", "ipopt", nlp, opts)
    return _SOLVERS[key]


def _fit(
    pb: _Problem, starts: np.ndarray, Q0: np.ndarray, b0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """ipopt fit on frame pairs (starts, starts+1); Q0 [2n, nq] initial joints (pairs stacked).

    Returns (b relative to the nominal, Q [2n, nq], margin m, info).
    """
    r, s = pb.robot, pb.settings
    lo, hi = r.lower, r.upper
    rng = hi - lo
    n, nq = len(starts), r.nq
    K = 2 * n
    solver = _solver(pb.spec, lo, hi, n, s)
    frames = np.concatenate([starts, starts + 1])
    T = pb.poses[frames]
    P = np.concatenate([T[:, :3, :3].reshape(K, 9), T[:, :3, 3]], axis=1)  # [K, 12]
    dt = pb.t[starts + 1] - pb.t[starts]
    mj0 = _margins(Q0, lo, hi).min(axis=0)
    n_eq, n_in = 6 * K, 2 * nq * K + nq
    box = np.array([s.max_offset_position] * 3 + [s.max_offset_rotation] * 3)
    # Joints may leave their limits inside the fit (m < 0 then says so); the box only keeps
    # ipopt away from wrapped-around solutions.
    sol = solver(
        x0=np.concatenate([b0, [mj0.min()], mj0, Q0.ravel()]),
        p=np.concatenate([pb.nominal.ravel(order="F"), P.ravel(), dt]),
        lbx=np.concatenate([-box, -np.inf * np.ones(1 + nq), np.tile(lo - 0.5 * rng, K)]),
        ubx=np.concatenate([box, np.inf * np.ones(1 + nq), np.tile(hi + 0.5 * rng, K)]),
        lbg=np.zeros(n_eq + n_in),
        ubg=np.concatenate([np.zeros(n_eq), np.inf * np.ones(n_in)]),
    )
    xs = np.asarray(sol["x"]).ravel()
    stats = solver.stats()
    info = {
        "status": stats["return_status"],
        "iterations": int(stats["iter_count"]),
        "objective": float(sol["f"]),
    }
    return xs[:6], xs[7 + nq :].reshape(K, nq), float(xs[6]), info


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


def _sweep(pb: _Problem, base: np.ndarray, starts: np.ndarray, Qfit: np.ndarray) -> Identifiability:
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
            mj = _margins(Q, lo, hi).min(axis=0)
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
    pb = _Problem(r, ARMS[robot], poses, t, nom, s)
    t0 = time.perf_counter()
    Q_all, pos_res, rot_res = _ik_all(r, nom, poses, mid_configuration(r))
    frame_margin = _margins(Q_all, r.lower, r.upper).min(axis=1)
    starts = _pick_starts(len(k), s.n_pairs - s.n_worst)
    starts = np.union1d(starts, _worst_starts(frame_margin, starts, s.n_worst))
    b = np.zeros(6)
    rounds, best = [], None
    for _ in range(s.rounds):
        Q0 = Q_all[np.concatenate([starts, starts + 1])]
        b_new, Qfit, m, info = _fit(pb, starts, Q0, b)
        base = perturb(nom, b_new)
        Q_new, pr, rr = _ik_all(r, base, poses, Qfit[0])
        frame_margin = _margins(Q_new, r.lower, r.upper).min(axis=1)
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
