"""The twin: joint streams in, the 19 JIGSAWS kinematic variables per arm out.

`Twin` is the fitted-model side (the arms' robots and their chains, immutable); `Twin.stream()`
gives a `TwinStream` holding one stream's state (the previous sample) whose `step` is the
streaming path (one sample, all arms); `Twin.run` is the batch path (a whole Trajectory). Both
run the compiled kernels of `twin.fk_kernel` (the same function per sample), so they give the
same bits (tested). Velocities are causal backward differences over the previous sample and its
timestamp; the first sample of a stream has zero velocity. An arm whose chain `ChainFK` cannot
compile gets its pose from Pinocchio per sample (both paths).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pinocchio as pin

from robots import Robot, RobotError, load
from twin.fk import ChainFK
from twin.types import N_KIN, Kinematics, Trajectory, TwinInputError


def log3_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of [N, 3, 3] rotations (the SO(3) log), accurate near 0 and pi."""
    vee = 0.5 * np.stack(
        [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1
    )
    s = np.linalg.norm(vee, axis=1)
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    theta = np.arctan2(s, c)
    small = s < 1e-8
    scale = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, s))
    out = vee * scale[:, None]
    for i in np.flatnonzero(c < -0.99):  # near pi the skew part loses the axis: ask Pinocchio
        out[i] = pin.log3(R[i])
    return out


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) of Ra^T Rb for stacks of [N, 3, 3] rotations, exact near 0 (unlike arccos)."""
    rel = np.einsum("nji,njk->nik", Ra, Rb)
    cos = 0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0)
    vee = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], 1
    )
    return np.arctan2(0.5 * np.linalg.norm(vee, axis=1), cos)


class ArmRows(Mapping):
    """{arm: 19 variables} over the rows of one [A, 19] array (what `TwinStream.step_rows`
    gives, copied): a read-only mapping that costs one object per sample, not a dict."""

    __slots__ = ("_index", "rows")

    def __init__(self, index: Mapping[str, int], rows: np.ndarray) -> None:
        self._index, self.rows = index, rows

    def __getitem__(self, arm: str) -> np.ndarray:
        return self.rows[self._index[arm]]

    def __iter__(self):
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def __repr__(self) -> str:
        return f"ArmRows({dict(self)!r})"


def kernel_array(x) -> np.ndarray:
    """x as a writable C-contiguous float64 array, copied only when it is not one: numba
    compiles a kernel anew for each array type it sees (read-only arrays, e.g. decoded from a
    log, are a type of their own), and a compile costs seconds."""
    return np.require(x, dtype=np.float64, requirements=("C", "W"))


def _kernels():
    """`twin.fk_kernel`, imported on first use: numba takes ~0.5 s to import, which commands
    that never run the twin (`twin fk`, `twin info`: `import twin` loads this module) skip."""
    from twin import fk_kernel

    return fk_kernel


def _as_robot(r: Robot | str) -> Robot:
    return r if isinstance(r, Robot) else load(r)


class TwinStream:
    """One stream through a twin: `step(t, q_by_arm, jaw_by_arm) -> {arm: 19 variables}`.

    The per-sample work is one call of the compiled `twin.fk_kernel.twin_step` on the stream's
    own buffers; `step_rows` returns them without copying (the monitor's path)."""

    def __init__(self, robots: Mapping[str, Robot], chains: Mapping[str, ChainFK | None]) -> None:
        self.robots = robots
        self.arms = tuple(robots)
        self._nq = {arm: r.nq for arm, r in robots.items()}
        A, nq = len(self.arms), max(self._nq.values())
        self._mixed = min(self._nq.values()) != nq
        self._kernels = _kernels()
        self._joints, self._spec = self._kernels.pack_chains([chains[a] for a in self.arms])
        # arms whose chain is not compiled: their pose comes from Pinocchio each sample
        self._pin = [(a, arm) for a, arm in enumerate(self.arms) if chains[arm] is None]
        self._data = {arm: robots[arm].new_data() for _, arm in self._pin}
        # the last sample's joints and jaws in arm order (inputs of the kernel, read by the
        # monitor's envelope step)
        self.q_rows = np.zeros((A, nq))
        self.jaw_rows = np.zeros(A)
        self._K = np.zeros((A, N_KIN))
        self._clock = np.zeros(2)  # previous time, samples so far
        # load (or compile) the kernel now, not at the first sample of a live stream
        self._kernels.twin_step(
            0.0, self.q_rows.copy(), self.jaw_rows.copy(), self._K.copy(), np.zeros(2),
            self._joints, self._spec,
        )  # fmt: skip

    def reset(self) -> None:
        """Forget the stream's past (the next sample starts with zero velocity)."""
        self._clock[:] = 0.0

    def step(
        self, t: float, q_by_arm: Mapping[str, np.ndarray], jaw_by_arm: Mapping[str, float]
    ) -> dict[str, np.ndarray]:
        """One sample through every arm: returns {arm: 19 variables} (arrays of its own)."""
        return dict(zip(self.arms, self.step_rows(t, q_by_arm, jaw_by_arm).copy(), strict=True))

    def step_rows(
        self, t: float, q_by_arm: Mapping[str, np.ndarray], jaw_by_arm: Mapping[str, float]
    ) -> np.ndarray:
        """One sample: the [A, 19] variables in arm order, the stream's buffer (overwritten by
        the next step: copy what you keep)."""
        Q, J = self.q_rows, self.jaw_rows
        for a, arm in enumerate(self.arms):
            try:
                q = q_by_arm[arm]
            except (KeyError, TypeError):
                missing = sorted(set(self.arms) - set(q_by_arm or ()))
                raise TwinInputError(
                    f"sample {self.index}: no joint values for arm(s) {missing}"
                ) from None
            try:
                if len(q) != self._nq[arm]:
                    raise ValueError
                if self._mixed:  # arms with fewer joints use the first columns
                    Q[a, : len(q)] = q
                else:
                    Q[a] = q
            except (TypeError, ValueError):
                raise TwinInputError(
                    f"arm {arm!r}, sample {self.index}: {np.size(q)} joint values, "
                    f"robot {self.robots[arm].name!r} has {self._nq[arm]}"
                ) from None
            try:
                J[a] = jaw_by_arm.get(arm, 0.0)
            except (TypeError, ValueError):
                raise TwinInputError(
                    f"arm {arm!r}, sample {self.index}: jaw is not a number"
                ) from None
        if self._pin:
            self._pin_poses(Q)
        code = self._kernels.twin_step(
            float(t), Q, J, self._K, self._clock, self._joints, self._spec
        )
        if code:
            self._raise(code, t)
        return self._K

    @property
    def index(self) -> int:
        """The index of the next sample."""
        return int(self._clock[1])

    def _pin_poses(self, Q: np.ndarray) -> None:
        for a, arm in self._pin:
            r = self.robots[arm]
            pin.forwardKinematics(r.model, self._data[arm], r.configuration(Q[a, : r.nq]))
            M = pin.updateFramePlacement(r.model, self._data[arm], r.tool_frame_id)
            self._joints[a, -1, :9] = M.rotation.reshape(9)
            self._joints[a, -1, 9:12] = M.translation

    def _raise(self, code: int, t: float) -> None:
        i = self.index
        if code == self._kernels.BAD_TIME:
            raise TwinInputError(f"sample {i}: non-finite timestamp {t}")
        if code == self._kernels.TIME_BACK:
            raise TwinInputError(
                f"sample {i}: time {t} does not increase (previous {self._clock[0]})"
            )
        raise TwinInputError(f"arm {self.arms[code - 1]!r}, sample {i}: non-finite joint value")


class Twin:
    """Kinematic twin of a set of arms, e.g. `Twin({"left": "raven2_left", ...})`.

    Holds no stream state: `stream()` makes a `TwinStream` per stream."""

    def __init__(self, robots_by_arm: Mapping[str, Robot | str]) -> None:
        if not robots_by_arm:
            raise RobotError("a twin needs at least one arm")
        self.robots = {arm: _as_robot(r) for arm, r in robots_by_arm.items()}
        # the arms' chains read off their Pinocchio models (None: not compilable)
        self.chains = {arm: _chain(r) for arm, r in self.robots.items()}

    @classmethod
    def for_trajectory(cls, traj: Trajectory) -> Twin:
        """A twin with the robots a trajectory names."""
        return cls(traj.robots())

    def stream(self) -> TwinStream:
        """Fresh per-stream state (the previous sample per arm), as `Model.createData()`."""
        return TwinStream(self.robots, self.chains)

    def run(self, traj: Trajectory) -> Kinematics:
        """The whole trajectory at once (the same bits as stepping through it)."""
        t = kernel_array(traj.t)
        validate_times(t)
        arms = {}
        for arm, robot in self.robots.items():
            if arm not in traj.arms:
                raise TwinInputError(f"trajectory has no arm {arm!r} (has {sorted(traj.arms)})")
            arms[arm] = self._run_arm(arm, robot, traj.arms[arm].q, traj.arms[arm].jaw, t)
        return Kinematics(t, arms)

    def _run_arm(self, arm: str, robot: Robot, Q, jaw, t) -> np.ndarray:
        Q, jaw = kernel_array(Q), kernel_array(jaw)
        validate_joints(arm, robot, Q, jaw)
        if self.chains[arm] is None:  # Pinocchio per sample: the stream's own path
            stream = TwinStream({arm: robot}, {arm: None})
            rows = [stream.step_rows(ti, {arm: q}, {arm: j}).copy() for ti, q, j in zip(
                t, Q, jaw, strict=True)]  # fmt: skip
            return np.concatenate(rows) if rows else np.zeros((0, N_KIN))
        kernels = _kernels()
        joints, spec = kernels.pack_chains([self.chains[arm]])
        out = np.empty((len(t), N_KIN))
        kernels.twin_run(t, Q, jaw, joints[0], spec[0], out)
        return out


def _chain(robot: Robot) -> ChainFK | None:
    try:
        return ChainFK(robot)
    except ValueError:
        return None


def validate_times(t: np.ndarray) -> None:
    """Timestamps must be finite and strictly increasing; the error names the sample."""
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise TwinInputError(f"sample {bad[0]}: non-finite timestamp")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = back[0] + 1
        raise TwinInputError(f"sample {i}: time {t[i]} does not increase (previous {t[i - 1]})")


def validate_joints(arm: str, robot: Robot, Q: np.ndarray, jaw: np.ndarray) -> None:
    """Joint rows must have the robot's joint count and finite values."""
    if Q.ndim != 2 or Q.shape[1] != robot.nq:
        raise TwinInputError(
            f"arm {arm!r}: {Q.shape[-1] if Q.ndim else 0} joint values per sample, "
            f"robot {robot.name!r} has {robot.nq}"
        )
    bad = np.flatnonzero(~(np.isfinite(Q).all(axis=1) & np.isfinite(jaw)))
    if bad.size:
        raise TwinInputError(f"arm {arm!r}, sample {bad[0]}: non-finite joint value")
