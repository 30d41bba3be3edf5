"""The base fit of the joint reconstruction (twin/jigsaws/reconstruct.py, step 2): casadi + ipopt.

Decision variables: the arm's base (3 translations + 3 Euler angles relative to the nominal,
in the nominal base frame), the joints of sampled frame pairs (k, k+1), each joint's smallest
normalised limit margin m_j and the overall one m. Constraints: the casadi modified-DH FK
(`casadi_fk`, built from robots.dh rows) puts the tool at each recorded pose; every joint of
every sampled frame keeps at least m_j of its range from either limit, m <= m_j. Objective:
-m - w_j * mean_j m_j + w_s * mean squared normalised joint speed + w_r * distance from the
nominal. `Settings` holds the weights and sizes of the whole reconstruction.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

import robots
from robots.dh import ArmSpec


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


def limit_margins(Q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """[N, nq] normalised distance to the nearer limit (negative outside)."""
    return np.minimum(Q - lo, hi - Q) / (hi - lo)


@dataclass
class FitProblem:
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


def fit_base(
    pb: FitProblem, starts: np.ndarray, Q0: np.ndarray, b0: np.ndarray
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
    mj0 = limit_margins(Q0, lo, hi).min(axis=0)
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
