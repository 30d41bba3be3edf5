"""Per-stream state of the safety envelope: `Envelope.stream()` -> `EnvelopeStream`.

The fitted `Envelope` holds the rules and bounds only; an `EnvelopeStream` holds one stream's
ring of recent samples (`monitors.envelope.kernel`) and evaluates one sample per `step` with the
compiled `envelope_step`, the function `Envelope.run` loops over a recording (the same bits:
values, bounds and violations; tested). `step_arrays` is the monitor's path: the twin's own
[A, 19] / [A, nq] / [A] buffers in, the number of violated rows out, and an `EnvelopeSample`
built only when asked for (`sample()`). The rows of real recordings (pose_consistency,
tracking_error) and arms whose jaw is unknown are filled in Python, only when present.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import TYPE_CHECKING

import numpy as np

from monitors.envelope.kernel import BAD_JOINTS, TIME_BACK, envelope_step, new_state
from monitors.envelope.robot_rows import RobotCheckStream
from monitors.envelope.rules import EnvelopeError, EnvelopeSample
from twin.types import N_KIN

if TYPE_CHECKING:
    from monitors.envelope.envelope import Envelope


class EnvelopeStream:
    """One stream through a fitted envelope (the envelope is only read)."""

    def __init__(self, env: Envelope) -> None:
        self.arms, self.nq, self.lag = env.arms, env.nq, env.lag
        self.table, self.layout = env.table, env.layout
        self._env = env
        self._gindex = env._gindex
        self._robots, self._config = env.robots, env.config
        A = len(self.arms)
        self._K = np.zeros((A, N_KIN))
        self._Q = np.zeros((A, self.nq))
        self._J = np.zeros(A)
        self._V = np.full((A, self.table.block), np.nan)
        self._viol = np.zeros(A * self.table.block, dtype=bool)
        self._gi = 0
        self._gesture = ""
        self.reset()
        # load (or compile) the kernel now, not at the first sample of a live stream
        ring, count = new_state(self.lag, A, self.nq)
        envelope_step(
            0.0, self._K, self._Q, self._J, True, 0, ring, count, env._cols, env._check,
            env._geo, self._V.copy(), self._viol.copy(),
        )  # fmt: skip

    def reset(self) -> None:
        """Forget the stream's past (the next sample is the first of a stream)."""
        self._ring, self._count = new_state(self.lag, len(self.arms), self.nq)
        self._checks = RobotCheckStream(self._robots, self.arms, self._config)

    def step(
        self,
        t: float,
        kin_by_arm: Mapping[str, np.ndarray],
        q_by_arm: Mapping[str, np.ndarray] | None = None,
        jaw_by_arm: Mapping[str, float] | None = None,
        gesture: str | None = None,
        *,
        pose_by_arm: Mapping[str, np.ndarray] | None = None,
        setpoint_by_arm: Mapping[str, np.ndarray] | None = None,
        jaw_unknown: Collection[str] = (),
    ) -> EnvelopeSample:
        """One sample: {arm: 19 variables}, optionally joints and jaw; the current gesture.

        Real recordings add the robot's own tool pose and joint setpoints per arm (the
        pose_consistency / tracking_error rows) and the arms whose jaw is unknown (their jaw
        rules are skipped)."""
        n = int(self._count[0])
        K, Q, J = self._K, self._Q, self._J
        for a, arm in enumerate(self.arms):
            try:
                K[a] = kin_by_arm[arm]
            except KeyError:
                raise EnvelopeError(f"sample {n}: no kinematics for arm {arm!r}") from None
            except ValueError as e:
                raise EnvelopeError(f"sample {n}, arm {arm!r}: {e}") from None
        if q_by_arm is not None:
            for a, arm in enumerate(self.arms):
                try:
                    Q[a] = q_by_arm[arm]
                    J[a] = jaw_by_arm[arm] if jaw_by_arm is not None else np.nan
                except KeyError:
                    raise EnvelopeError(f"sample {n}: no joints/jaw for arm {arm!r}") from None
                except ValueError as e:
                    raise EnvelopeError(f"sample {n}, arm {arm!r}: {e}") from None
        self.step_arrays(
            t, K, Q, J, q_by_arm is not None, gesture,
            kin_by_arm=kin_by_arm, q_by_arm=q_by_arm, pose_by_arm=pose_by_arm,
            setpoint_by_arm=setpoint_by_arm, jaw_unknown=jaw_unknown,
        )  # fmt: skip
        return self.sample()

    def step_arrays(
        self,
        t: float,
        K: np.ndarray,
        Q: np.ndarray,
        J: np.ndarray,
        joints: bool,
        gesture: str | None,
        *,
        kin_by_arm: Mapping[str, np.ndarray] | None = None,
        q_by_arm: Mapping[str, np.ndarray] | None = None,
        pose_by_arm: Mapping[str, np.ndarray] | None = None,
        setpoint_by_arm: Mapping[str, np.ndarray] | None = None,
        jaw_unknown: Collection[str] = (),
    ) -> int:
        """One sample from arrays in the envelope's arm order (K [A, 19], Q [A, nq], J [A];
        Q and J read when `joints`): the number of violated rows; `sample()` gives the rest.
        The keyword arguments are those of `step` for the rows of real recordings."""
        self._gesture = gesture or ""
        gi = self._gi = self._gindex.get(self._gesture, 0)
        env = self._env
        code = envelope_step(
            float(t), K, Q, J, joints, gi, self._ring, self._count, env._cols, env._check,
            env._geo, self._V, self._viol,
        )  # fmt: skip
        if code < 0:
            self._raise(code, t)
        if pose_by_arm is None and setpoint_by_arm is None and not jaw_unknown:
            self._checks.skip(t)  # simulated logs: nothing else to fill
            return code
        return self._rare_rows(
            t, K, kin_by_arm, q_by_arm if joints else None, pose_by_arm, setpoint_by_arm,
            jaw_unknown,
        )  # fmt: skip

    def sample(self) -> EnvelopeSample:
        """The last sample's values, bounds and violations (arrays of its own)."""
        env, gi = self._env, self._gi
        v = self._V.reshape(-1).copy()
        viol = v < env._lo_chk[gi]
        viol |= v > env._hi_chk[gi]
        return EnvelopeSample(self.table, v, env._lo_tab[gi], env._hi_tab[gi], viol, self._gesture)

    def _rare_rows(self, t, K, kin_by_arm, q_by_arm, pose_by_arm, setpoint_by_arm, jaw_unknown):
        """pose_consistency / tracking_error rows and unknown jaws; the new violation count."""
        lay, V = self.layout, self._V
        if kin_by_arm is None:
            kin_by_arm = dict(zip(self.arms, K, strict=True))
        V[:, lay.pose], V[:, lay.tracking] = self._checks.step(
            t, kin_by_arm, q_by_arm, pose_by_arm, setpoint_by_arm
        )
        for a, arm in enumerate(self.arms):
            if arm in jaw_unknown:
                V[a, lay.jaw] = np.nan
        env, v, viol = self._env, V.reshape(-1), self._viol
        np.less(v, env._lo_chk[self._gi], out=viol)
        viol |= v > env._hi_chk[self._gi]
        return int(np.count_nonzero(viol))

    def _raise(self, code: int, t: float) -> None:
        n = int(self._count[0])
        if code == TIME_BACK:
            raise EnvelopeError(f"sample {n}: time {t} does not increase")
        if code == BAD_JOINTS:
            raise EnvelopeError(f"sample {n}: non-finite joint value")
        raise EnvelopeError(f"sample {n}: non-finite kinematics or time")
