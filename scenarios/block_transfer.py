"""Block Transfer demonstrations for a two-arm Raven II or a dVRK PSM pair, as joint streams.

One arm (the transfer arm) reaches for a block on a small table, grasps it, lifts it, carries
it to a receptacle and releases it, then moves to an end point; the other arm holds a hover
pose with slow drift and a few small moves. Gestures, in this fixed order (probability-1
transitions): G12 reaching for the block, G2 positioning and grasping, G6 lifting, G5 moving
to the receptacle with the block in grip, G11 releasing the block and moving to the end point.

The task is planned in a world frame (z up, table top at z = 0, x to the operator's right,
y away from the operator); each arm's base (its remote centre of motion) has a fixed world
placement, and the twin's IK turns the Cartesian plan into joint streams in each base frame.
IK runs at `ik_rate_hz` (200 Hz by default) and the joints are interpolated with a cubic
spline to the output rate; the interpolated stream is checked against the Cartesian plan at
the output rate (it must stay within `MAX_STREAM_ERROR`), and every sample against the joint
limits. docs/simulator.md describes the task, the motion model and the metadata.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

import robots
from scenarios.block_setup import (
    ARM_MODELS,
    SimulationError,
    base_placements,
    check_robot,
    natural_joints,
)
from scenarios.motion import CartesianPath, Move, Oscillation, Profile, drift, tremor
from scenarios.subjects import SubjectStyle, subject_style
from twin.fk import batch_poses
from twin.ik import IK
from twin.kinematics import rotation_angle
from twin.progress import progress as show_progress
from twin.types import ArmJoints, Trajectory

GENERATOR = "surgical-twin 0.1.0 block_transfer v1"
GESTURES = ("G12", "G2", "G6", "G5", "G11")
MAX_STREAM_ERROR = 5e-5  # m: interpolated joint stream vs the Cartesian plan
DEFAULT_IK_RATE = 200.0  # Hz
MAX_PEAK_SPEED = 0.1  # m/s: moves are stretched (into the pause before) to stay below it
MIN_DURATION = 10.0  # s: shorter demos cannot fit the gestures' moves and jaw changes
RELEASE_AFTER = 0.722  # the jaw starts opening for the release after this fraction

# Table layout (world frame, m). The side sign s is -1 when the left arm transfers, +1 right.
BLOCK_SIZE = 0.01  # cube edge
RECEPTACLE_RADIUS = 0.015
RECEPTACLE_HEIGHT = 0.02  # its rim above the table; `position` is the centre of the opening


def _mid(robot: robots.Robot) -> np.ndarray:
    q = (robot.lower + robot.upper) / 2
    q[3:] = 0.0
    return q


# ---------------------------------------------------------------- plans


@dataclass(frozen=True)
class ArmPlan:
    """What one arm should do: Cartesian path (world), jaw profile, hand noise."""

    path: CartesianPath
    jaw: Profile
    noise: tuple[Oscillation, ...]

    def sample(self, t: np.ndarray) -> np.ndarray:
        """World tool targets [N, 4, 4] (path + tremor + drift) at times t."""
        pos, rot = self.path.sample(t)
        for osc in self.noise:
            pos = pos + osc.sample(t)
        T = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
        T[:, :3, :3] = rot
        T[:, :3, 3] = pos
        return T


class _Orienter:
    """Reachable world orientations at world positions, with given wrist angles."""

    def __init__(self, robot: robots.Robot, base: np.ndarray) -> None:
        self.robot, self.base, self.inv = robot, base, np.linalg.inv(base)

    def joints(self, p_world: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        p = self.inv[:3, :3] @ p_world + self.inv[:3, 3]
        return natural_joints(self.robot, p, wrist, _mid(self.robot))

    def __call__(self, p_world: np.ndarray, wrist: np.ndarray) -> Rotation:
        R = self.base[:3, :3] @ self.robot.tool_pose(self.joints(p_world, wrist))[:3, :3]
        return Rotation.from_matrix(R)


def _via(rng: np.random.Generator, p0: np.ndarray, p1: np.ndarray, curvature: float) -> np.ndarray:
    """A via point off the straight line (mostly sideways, a little up) by curvature * length."""
    d = p1 - p0
    length = np.linalg.norm(d)
    if length < 1e-6:
        return (p0 + p1) / 2
    side = np.cross(d / length, [0.0, 0.0, 1.0])
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0, 0])
    k = curvature * length * rng.uniform(0.5, 1.5)
    lateral = rng.choice([-1.0, 1.0]) * side * k
    return (p0 + p1) / 2 + lateral + np.array([0.0, 0.0, 0.5 * abs(k)])


def _fractions(style: SubjectStyle, rng: np.random.Generator) -> np.ndarray:
    """Gesture boundaries (fractions) for one demonstration: the subject's, jittered."""
    f = np.array(style.fractions) + rng.normal(0.0, 0.007, 4)
    f[0] = np.clip(f[0], 0.10, 0.18)
    f[1] = np.clip(f[1], f[0] + 0.12, 0.38)
    f[2] = np.clip(f[2], 0.44, 0.51)  # G5 starts at ~0.45-0.50 (fault windows depend on it)
    f[3] = np.clip(f[3], 0.70, 0.755)  # and ends at ~0.72
    return np.concatenate([[0.0], f, [1.0]])


def _layout(rng: np.random.Generator, side: float) -> dict[str, np.ndarray | float]:
    """Randomised scene: block, receptacle, start/end points, support-arm hover point."""
    u = rng.uniform
    return {
        "block": np.array([side * u(0.012, 0.03), u(-0.035, -0.018), BLOCK_SIZE / 2]),
        "block_yaw": float(u(-0.3, 0.3)),
        "receptacle": np.array([-side * u(0.0, 0.02), u(0.022, 0.038), RECEPTACLE_HEIGHT]),
        "home": np.array([side * u(0.03, 0.04), u(-0.02, -0.005), u(0.04, 0.05)]),
        "end": np.array([side * u(0.025, 0.035), u(0.0, 0.015), u(0.045, 0.055)]),
        "support": np.array([-side * u(0.04, 0.05), u(-0.025, -0.015), u(0.04, 0.05)]),
    }


def _pause(style: SubjectStyle, rng: np.random.Generator) -> float:
    return float(style.pause_s * rng.uniform(0.5, 1.5))


def _transfer_plan(
    style: SubjectStyle,
    rng: np.random.Generator,
    orient: _Orienter,
    scene: dict,
    tau: np.ndarray,
    jaw_max: float,
) -> tuple[ArmPlan, dict]:
    """The transfer arm's moves and jaw keyframes inside the gesture spans tau[0..5]."""
    n = rng.normal
    wrist = lambda: n(0.0, style.wrist_sd, 3)  # noqa: E731
    grip = float(np.clip(style.grip_angle + n(0, 0.02), 0.15, 0.30))
    approach = float(np.clip(style.approach_angle + n(0, 0.04), 0.6, 1.0))
    release = float(np.clip(style.release_angle + n(0, 0.04), 1.1, min(1.4, jaw_max - 0.04)))
    start_jaw = float(rng.uniform(0.3, 0.5))

    grasp_wrist = wrist() * 0.5 + [scene["block_yaw"], 0.0, 0.0]
    home = scene["home"]
    grasp = scene["block"] + n(0, 0.0003, 3)
    pregrasp = grasp + [*n(0, 0.002, 2), rng.uniform(0.015, 0.025)]
    lift = grasp + [*n(0, 0.002, 2), style.lift_height * rng.uniform(0.85, 1.15)]
    aim = np.clip(
        n(0, 0.1 * RECEPTACLE_RADIUS, 2), -0.3 * RECEPTACLE_RADIUS, 0.3 * RECEPTACLE_RADIUS
    )
    release_pt = scene["receptacle"] + [*aim, rng.uniform(0.008, 0.015)]
    above = release_pt + [*n(0, 0.002, 2), rng.uniform(0.008, 0.015)]
    end = scene["end"]
    poses: dict[str, tuple[np.ndarray, Rotation]] = {}

    def pose(name: str, p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, Rotation]:
        poses[name] = (p, orient(p, w))
        return poses[name]

    moves: list[Move] = []
    cur = pose("home", home, wrist())

    def move_to(
        t0: float, t1: float, target: tuple[np.ndarray, Rotation], curv: float, earliest=0.0
    ) -> None:
        """Append a move; one too fast for a hand starts earlier, eating the pause before."""
        nonlocal cur
        via = _via(rng, cur[0], target[0], curv)
        length = np.linalg.norm(via - cur[0]) + np.linalg.norm(target[0] - via)
        shortest = max(0.3, 1.875 * length / MAX_PEAK_SPEED)
        gesture_start = tau[np.searchsorted(tau, t0, side="right") - 1]  # never leave it
        t0 = max(earliest, gesture_start, moves[-1].t1 if moves else 0.0, min(t0, t1 - shortest))
        moves.append(Move(t0, t1, cur[0], target[0], via, cur[1], target[1]))
        cur = target

    d = np.diff(tau)
    # G12: reach from home to above the block; the jaw opens on the way.
    t = tau[0] + _pause(style, rng)
    move_to(
        t,
        tau[1] - 0.1 * _pause(style, rng),
        pose("pregrasp", pregrasp, grasp_wrist),
        style.curvature,
    )
    jaw_open = tau[0] + rng.uniform(0.2, 0.4) * d[0]
    jaw_t = [0.0, jaw_open, jaw_open + style.jaw_time_s]
    jaw_v = [start_jaw, start_jaw, approach]
    # G2: descend, miss by a millimetre or two, correct, then close on the block.
    t_desc = tau[1] + 0.45 * d[1]
    miss = rng.normal(0, 0.0015, 3) * [1, 1, 0.5]
    move_to(tau[1], t_desc, (grasp + miss, poses["pregrasp"][1]), 0.02)
    t_close = tau[1] + 0.78 * d[1]
    window = t_close - 0.05 * d[1] - t_desc
    # Corrections are slow small moves (>= 0.4 s each): as many as the subject makes and fit.
    n_corr = int(max(0, min(3, rng.poisson(style.corrections), window // 0.4 - 1)))
    slots = np.linspace(t_desc, t_desc + window, n_corr + 2)
    for k in range(n_corr + 1):
        frac = (n_corr - k) / (n_corr + 1)  # the last correction lands on the block
        target = grasp + miss * frac * rng.uniform(0.3, 0.8)
        t0 = slots[k] + 0.25 * (slots[k + 1] - slots[k])
        move_to(t0, slots[k + 1], (target, poses["pregrasp"][1]), 0.0)
    close_end = min(t_close + style.jaw_time_s, tau[2] - 0.1)
    jaw_t += [t_close, close_end]
    jaw_v += [approach, grip]
    # G6: lift the block straight up (a little sideways drift).
    move_to(
        tau[2] + _pause(style, rng) * 0.5, tau[3] - 0.05 * d[2], pose("lift", lift, wrist()), 0.05
    )
    # G5: carry to above the receptacle, then lower to the release point.
    t_above = tau[3] + rng.uniform(0.72, 0.8) * d[3]
    move_to(tau[3] + 0.02 * d[3], t_above, pose("above", above, wrist()), style.curvature)
    move_to(
        t_above + 0.03 * d[3], tau[4] - 0.02 * d[3], pose("release", release_pt, wrist() * 0.5), 0.0
    )
    # G11: open the jaw (the release), pause, move to the end point.
    t_rel = max(tau[4] + rng.uniform(0.1, 0.25), RELEASE_AFTER * tau[5] + rng.uniform(0, 0.1))
    rel_end = t_rel + style.jaw_time_s
    jaw_t += [t_rel, rel_end]
    jaw_v += [grip, release]
    t_leave = rel_end + _pause(style, rng) + 0.2
    t_end = tau[5] - max(0.3, _pause(style, rng))
    move_to(t_leave, t_end, pose("end", end, wrist()), style.curvature, earliest=rel_end + 0.1)
    jaw_t.append(tau[5] + 1.0)
    jaw_v.append(release)

    plan = ArmPlan(
        CartesianPath(poses["home"][0], poses["home"][1], moves),
        Profile(tuple(jaw_t), tuple(jaw_v)),
        (
            tremor(rng, style.tremor_amplitude, style.tremor_hz),
            drift(rng, style.drift_amplitude),
        ),
    )
    info = {
        "grip_angle": grip,
        "approach_angle": approach,
        "release_angle": release,
        "grasp_point": grasp,
        "release_point": release_pt,
        "end_point": end,
        "grasp_time": close_end,
        "release_time": [t_rel, rel_end],
    }
    return plan, info


def _support_plan(
    style: SubjectStyle, rng: np.random.Generator, orient: _Orienter, hover: np.ndarray, T: float
) -> ArmPlan:
    """The other arm: hovers with drift, makes one to three small slow moves."""
    wrist = lambda: rng.normal(0.0, 0.5 * style.wrist_sd, 3)  # noqa: E731
    cur = (hover, orient(hover, wrist()))
    start = cur
    moves = []
    k = int(rng.integers(1, 4))
    edges = np.linspace(0.0, T, k + 1)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        dur = min(rng.uniform(1.0, 2.5), 0.6 * (b - a))
        t0 = rng.uniform(a + 0.2, max(a + 0.3, b - dur - 0.2))
        p = hover + rng.normal(0, 0.004, 3)
        target = (p, orient(p, wrist()))
        moves.append(Move(t0, t0 + dur, cur[0], p, _via(rng, cur[0], p, 0.1), cur[1], target[1]))
        cur = target
    # Jaw: held, with one slow change (over 1-2 s) inside each of k equal slots.
    jt, jv = [0.0], [float(rng.uniform(0.3, 0.5))]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        dur = min(rng.uniform(1.0, 2.0), 0.5 * (b - a))
        t0 = rng.uniform(a + 0.1, b - dur - 0.1)
        jt += [t0, t0 + dur]
        jv += [jv[-1], float(np.clip(jv[-1] + rng.normal(0, 0.06), 0.2, 0.6))]
    jaw = Profile((*jt, T + 1.0), (*jv, jv[-1]))
    noise = (
        tremor(rng, 0.8 * style.tremor_amplitude, style.tremor_hz),
        drift(rng, 3.0 * style.drift_amplitude, max_hz=0.15),
    )
    return ArmPlan(CartesianPath(start[0], start[1], moves), jaw, noise)


# ---------------------------------------------------------------- joints


def joint_stream(
    robot: robots.Robot,
    base: np.ndarray,
    plan: ArmPlan,
    t_out: np.ndarray,
    ik_rate_hz: float,
    q0: np.ndarray,
) -> tuple[np.ndarray, dict]:
    """Joint stream [N, 6] at t_out that follows the plan, and IK statistics.

    IK on a grid at ik_rate_hz (or on t_out itself when that is not denser), warm-started
    sample to sample, then a cubic spline per joint to t_out. Raises SimulationError when an
    IK solve fails, a sample leaves the joint limits or the stream strays from the plan by
    more than MAX_STREAM_ERROR.
    """
    inv = np.linalg.inv(base)
    rate = 1.0 / np.median(np.diff(t_out)) if len(t_out) > 1 else ik_rate_hz
    dense = ik_rate_hz >= rate * 0.999
    if dense:
        t_ik = t_out
    else:
        t_ik = np.linspace(
            t_out[0], t_out[-1], int(np.ceil((t_out[-1] - t_out[0]) * ik_rate_hz)) + 1
        )
    targets = inv @ plan.sample(t_ik)
    Q_ik, results = IK(robot).track(targets, q0)
    failed = [i for i, r in enumerate(results) if not r.success]
    if failed:
        i = failed[0]
        raise SimulationError(
            f"{robot.name}: IK failed at t={t_ik[i]:.3f} s ({len(failed)} of {len(t_ik)} solves)"
        )
    Q = Q_ik if dense else CubicSpline(t_ik, Q_ik, axis=0)(t_out)
    outside = np.flatnonzero(np.any((Q < robot.lower) | (Q > robot.upper), axis=1))
    if len(outside):
        raise SimulationError(f"{robot.name}: {len(outside)} samples outside the joint limits")
    want = plan.sample(t_out) if not dense else None
    got = batch_poses(robot, Q)
    ref = inv @ want if want is not None else targets
    pos_err = np.linalg.norm(got[:, :3, 3] - ref[:, :3, 3], axis=1)
    rot_err = rotation_angle(got[:, :3, :3], ref[:, :3, :3])
    if pos_err.max() > MAX_STREAM_ERROR:
        raise SimulationError(
            f"{robot.name}: joint stream strays {pos_err.max() * 1e3:.4f} mm from the plan"
        )
    margin = np.minimum(Q - robot.lower, robot.upper - Q) / (robot.upper - robot.lower)
    stats = {
        "ik_rate_hz": float(rate if dense else ik_rate_hz),
        "solves": len(t_ik),
        "max_iterations": int(max(r.iterations for r in results)),
        "max_ik_position_error": float(max(r.position_error for r in results)),
        "max_ik_rotation_error": float(max(r.rotation_error for r in results)),
        "max_stream_position_error": float(pos_err.max()),
        "max_stream_rotation_error": float(rot_err.max()),
        "min_relative_joint_margin": float(margin.min()),
    }
    return Q, stats


# ---------------------------------------------------------------- demonstrations


def demo_rng(seed: int, subject: int, trial: int) -> np.random.Generator:
    """The generator of one demonstration, from (seed, subject, trial) alone."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(subject), int(trial)]))


def _as_list(x: np.ndarray | float) -> list | float:
    return np.asarray(x, dtype=float).tolist()


def simulate_demo(
    robot: str,
    subject: SubjectStyle | int,
    trial: int,
    rng: np.random.Generator,
    rate_hz: float = 1000.0,
    *,
    transfer_arm: str | None = None,
    duration_s: float | None = None,
    ik_rate_hz: float = DEFAULT_IK_RATE,
    seed: int | None = None,
) -> Trajectory:
    """One Block Transfer demonstration on set-up `robot` ("raven2" or "dvrk").

    `transfer_arm` defaults to alternating with the trial ("left" on odd trials);
    `duration_s` overrides the subject's drawn duration (short demos for tests); `seed` is
    only recorded in the metadata.
    """
    check_robot(robot)
    style = subject_style(subject) if isinstance(subject, int) else subject
    arm_t = transfer_arm or ("left" if trial % 2 else "right")
    if arm_t not in ("left", "right"):
        raise ValueError(f"transfer_arm must be 'left' or 'right', got {arm_t!r}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if duration_s is not None and duration_s < MIN_DURATION:
        raise ValueError(f"duration_s must be >= {MIN_DURATION} s, got {duration_s}")
    arm_s = "right" if arm_t == "left" else "left"
    side = -1.0 if arm_t == "left" else 1.0
    bases = base_placements(robot)
    models = {arm: robots.load(name) for arm, name in ARM_MODELS[robot].items()}

    T = duration_s or float(style.duration_s * np.exp(rng.normal(0, style.duration_sd)))
    tau = _fractions(style, rng) * T
    scene = _layout(rng, side)
    orient_t = _Orienter(models[arm_t], bases[arm_t])
    orient_s = _Orienter(models[arm_s], bases[arm_s])
    jaw_max = models[arm_t].jaw_upper
    plan_t, info = _transfer_plan(style, rng, orient_t, scene, tau, jaw_max)
    plan_s = _support_plan(style, rng, orient_s, scene["support"], T)

    n = int(round(T * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    arms, ik_stats = {}, {}
    for arm, plan, orient in ((arm_t, plan_t, orient_t), (arm_s, plan_s, orient_s)):
        p0 = plan.path.sample(t[:1])[0][0]
        q0 = orient.joints(p0, np.zeros(3))
        q, ik_stats[arm] = joint_stream(models[arm], bases[arm], plan, t, ik_rate_hz, q0)
        m = models[arm]
        jaw = np.clip(plan.jaw.sample(t), m.jaw_lower, m.jaw_upper)
        arms[arm] = ArmJoints(m.name, q, jaw)

    gesture = np.array(GESTURES, dtype=object)[
        np.clip(np.searchsorted(tau[1:-1], t, side="right"), 0, len(GESTURES) - 1)
    ].astype(str)
    meta = {
        "robot": robot,
        "task": "block_transfer",
        "subject": style.name,
        "trial": int(trial),
        "rate_hz": float(rate_hz),
        "seed": seed,
        "generator": GENERATOR,
        "bases": {arm: bases[arm].tolist() for arm in ("left", "right")},
        "transfer_arm": arm_t,
        "support_arm": arm_s,
        "block": {
            "position": _as_list(scene["block"]),
            "size": BLOCK_SIZE,
            "yaw": scene["block_yaw"],
        },
        "receptacle": {
            "position": _as_list(scene["receptacle"]),
            "radius": RECEPTACLE_RADIUS,
            "height": RECEPTACLE_HEIGHT,
        },
        "end_point": _as_list(info["end_point"]),
        "grasp_point": _as_list(info["grasp_point"]),
        "release_point": _as_list(info["release_point"]),
        "grip_angle": info["grip_angle"],
        "approach_angle": info["approach_angle"],
        "release_angle": info["release_angle"],
        "grasp_time": float(info["grasp_time"]),
        "release_time": _as_list(info["release_time"]),
        "gestures": {g: [float(tau[i]), float(tau[i + 1])] for i, g in enumerate(GESTURES)},
        "style": style.as_dict(),
        "ik": ik_stats,
    }
    return Trajectory(t, arms, gesture=gesture, meta=meta)


def demo_plan(n_subjects: int, n_demos: int) -> list[tuple[int, int]]:
    """(subject, trial) of each demonstration: n_demos spread over subjects in blocks."""
    if n_subjects < 1 or n_demos < 0:
        raise ValueError(f"need >= 1 subject and >= 0 demos, got {n_subjects}, {n_demos}")
    out = []
    for s in range(1, n_subjects + 1):
        count = n_demos // n_subjects + (1 if s <= n_demos % n_subjects else 0)
        out += [(s, trial) for trial in range(1, count + 1)]
    return out


def iter_demos(
    robot: str,
    n_subjects: int,
    n_demos: int,
    seed: int,
    rate_hz: float = 1000.0,
    **kwargs,
) -> Iterator[Trajectory]:
    """Demonstrations one at a time (each from its own (seed, subject, trial) generator)."""
    for subject, trial in demo_plan(n_subjects, n_demos):
        rng = demo_rng(seed, subject, trial)
        yield simulate_demo(robot, subject, trial, rng, rate_hz, seed=int(seed), **kwargs)


def simulate_set(
    robot: str,
    n_subjects: int,
    n_demos: int,
    seed: int,
    rate_hz: float = 1000.0,
    progress: bool = True,
    **kwargs,
) -> list[Trajectory]:
    """n_demos demonstrations spread over n_subjects subjects (see `demo_plan`)."""
    demos = iter_demos(robot, n_subjects, n_demos, seed, rate_hz, **kwargs)
    total = len(demo_plan(n_subjects, n_demos))
    return list(show_progress(demos, "simulate", "demo", total, enabled=progress))


def world_tool_positions(traj: Trajectory) -> dict[str, np.ndarray]:
    """Tool-tip positions [N, 3] per arm in the world frame (base placement x twin FK)."""
    out = {}
    for arm, a in traj.arms.items():
        B = np.asarray(traj.meta["bases"][arm], dtype=float)
        p = batch_poses(robots.load(a.robot), a.q)[:, :3, 3]
        out[arm] = p @ B[:3, :3].T + B[:3, 3]
    return out


def summary(metas: list[Mapping]) -> dict:
    """JSON-able summary of a set from the demos' meta: per-subject durations, transfer
    arms, IK residuals (pass `[d.meta for d in demos]`)."""
    subjects: dict[str, list[float]] = {}
    for m in metas:
        subjects.setdefault(str(m["subject"]), []).append(m["gestures"]["G11"][1])
    ik = [s for m in metas for s in m["ik"].values()]
    arms = [m["transfer_arm"] for m in metas]
    return {
        "demos": len(metas),
        "durations": {
            s: {"n": len(v), "mean": float(np.mean(v)), "min": min(v), "max": max(v)}
            for s, v in subjects.items()
        },
        "transfer_arm": {a: arms.count(a) for a in ("left", "right")},
        "ik_solves": int(sum(s["solves"] for s in ik)),
        "max_ik_position_error": max((s["max_ik_position_error"] for s in ik), default=0.0),
        "max_ik_rotation_error": max((s["max_ik_rotation_error"] for s in ik), default=0.0),
        "max_stream_position_error": max((s["max_stream_position_error"] for s in ik), default=0.0),
        "min_relative_joint_margin": min((s["min_relative_joint_margin"] for s in ik), default=1.0),
    }
