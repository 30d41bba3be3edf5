"""Per-stream state of the safety envelope: `Envelope.stream()` -> `EnvelopeStream`.

The fitted `Envelope` holds the rules and bounds only; an `EnvelopeStream` holds one stream's
rings (timestamps, joints, lag velocities, the previous sample) and evaluates one sample per
`step` with the same IEEE operations in the same order as `Envelope.run` (bit-identical
values, bounds and violations; tested).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import TYPE_CHECKING

import numpy as np

from monitors.envelope_robot import RobotCheckStream
from monitors.envelope_rules import EnvelopeError, EnvelopeSample
from twin.types import GRIP, N_KIN

if TYPE_CHECKING:
    from monitors.envelope import Envelope


class EnvelopeStream:
    """One stream through a fitted envelope (the envelope is only read)."""

    def __init__(self, env: Envelope) -> None:
        self.arms, self.nq, self.lag = env.arms, env.nq, env.lag
        self.table, self.layout = env.table, env.layout
        # the flat bound tables and region parameters, as the envelope precomputed them
        self._gindex = env._gindex
        self._lo_chk, self._hi_chk = env._lo_chk, env._hi_chk
        self._lo_tab, self._hi_tab = env._lo_tab, env._hi_tab
        self._cen_l, self._wht_l = env._cen_l, env._wht_l
        self._robots, self._config = env.robots, env.config
        self.reset()

    def reset(self) -> None:
        """Forget the stream's past (the next sample is the first of a stream)."""
        A, nq, h = len(self.arms), self.nq, self.lag
        self._n = 0
        self._t = [0.0] * (2 * h + 1)  # ring of timestamps (Python floats: cheap to index)
        self._q = np.zeros((2 * h + 1, A, nq))  # ring of joint rows
        self._qn = 0  # consecutive samples with joints
        self._vh: list[np.ndarray | None] = [None] * (h + 1)  # ring of lag-h joint velocities
        self._vring = [[(0.0, 0.0, 0.0)] * A for _ in range(h + 1)]  # ring of tool velocities
        self._prev_l: list[list[float]] = []  # previous sample's variables per arm
        self._K = np.zeros((A, N_KIN))
        self._V = V = np.full((A, self.table.block), np.nan)
        # views of V written in place each sample: joints, velocities, accelerations, and the
        # kinematic + workspace + learned rows
        lay = self.layout
        self._Vq, self._Vv = V[:, lay.joint_position], V[:, lay.joint_velocity]
        self._Va, self._Vk = V[:, lay.joint_acceleration], V[:, lay.kin]
        self._zk = np.zeros(A * N_KIN)  # x . 0 is NaN unless every x is finite
        self._zq = np.zeros(A * nq)
        self._g_last: str | None = None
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
        n, h = self._n, self.lag
        L2 = 2 * h + 1
        K, V = self._K, self._V
        for a, arm in enumerate(self.arms):
            try:
                K[a] = kin_by_arm[arm]
            except KeyError:
                raise EnvelopeError(f"sample {n}: no kinematics for arm {arm!r}") from None
            except ValueError as e:
                raise EnvelopeError(f"sample {n}, arm {arm!r}: {e}") from None
        # one dot product instead of isfinite + all (K . 0 is 0 only when K is all finite)
        if not (math.isfinite(K.ravel().dot(self._zk)) and math.isfinite(t)):
            raise EnvelopeError(f"sample {n}: non-finite kinematics or time")
        if n and t <= self._t[(n - 1) % L2]:
            raise EnvelopeError(f"sample {n}: time {t} does not increase")
        slot = n % L2
        self._t[slot] = float(t)
        V.fill(np.nan)
        if q_by_arm is not None:
            self._step_joints(n, slot, q_by_arm, jaw_by_arm)
        else:
            self._qn = 0
        gi = self._gindex.get(gesture or "", 0)
        self._step_kin(n, t, gi)
        lay = self.layout
        V[:, lay.pose], V[:, lay.tracking] = self._checks.step(
            t, kin_by_arm, q_by_arm, pose_by_arm, setpoint_by_arm
        )
        for a, arm in enumerate(self.arms):
            if arm in jaw_unknown:
                V[a, lay.jaw] = np.nan
        v = V.reshape(-1).copy()
        # the check tables hold NaN for disabled rows: (v < NaN) and (v > NaN) are False, as
        # `& enabled` made them
        viol = v < self._lo_chk[gi]
        viol |= v > self._hi_chk[gi]
        self._n = n + 1
        return EnvelopeSample(
            self.table, v, self._lo_tab[gi], self._hi_tab[gi], viol, gesture or ""
        )

    def _step_joints(self, n, slot, q_by_arm, jaw_by_arm) -> None:
        h, L2 = self.lag, 2 * self.lag + 1
        Qr, T, V = self._q, self._t, self._V
        jaw_col = self.layout.grasper_range
        for a, arm in enumerate(self.arms):
            try:
                Qr[slot, a] = q_by_arm[arm]
                V[a, jaw_col] = jaw_by_arm[arm] if jaw_by_arm is not None else np.nan
            except KeyError:
                raise EnvelopeError(f"sample {n}: no joints/jaw for arm {arm!r}") from None
            except ValueError as e:
                raise EnvelopeError(f"sample {n}, arm {arm!r}: {e}") from None
        q = Qr[slot]
        if not math.isfinite(q.ravel().dot(self._zq)):
            raise EnvelopeError(f"sample {n}: non-finite joint value")
        self._Vq[...] = q
        k, tn = self._qn, T[slot]
        if k >= 1:
            p = (n - 1) % L2
            self._Vv[...] = (q - Qr[p]) / (tn - T[p])
        if k >= h:
            # the lag-h velocity, kept: h samples later it is the older one of the second
            # difference (the same operations on the same values as computing it again)
            i1 = (n - h) % L2
            v1 = (q - Qr[i1]) / (tn - T[i1])
            self._vh[n % (h + 1)] = v1
            if k >= 2 * h:
                v0 = self._vh[(n - h) % (h + 1)]
                i2 = (n - 2 * h) % L2
                self._Va[...] = (v1 - v0) / (0.5 * (tn - T[i2]))
        self._qn = k + 1

    def _step_kin(self, n: int, t: float, gi: int) -> None:
        """Kinematic, workspace and learned rows of one sample, in Python floats: for two arms
        this is several times cheaper than numpy on 3-vectors, and the same IEEE operations in
        the same order as `_kin_values` / `_region` give the same bits."""
        h, sqrt = self.lag, math.sqrt
        ring, prev = self._vring, self._prev_l
        vslot, old = n % (h + 1), (n - h) % (h + 1)
        dt = t - float(self._t[(n - h) % (2 * h + 1)]) if n >= h + 1 else 0.0
        kl = self._K.tolist()
        cen, wht = self._cen_l[gi], self._wht_l[gi]
        nan = math.nan
        rows = []
        for a, k in enumerate(kl):
            x, y, z, vx, vy, vz, g = k[0], k[1], k[2], k[12], k[13], k[14], k[GRIP]
            speed = sqrt(vx * vx + vy * vy + vz * vz)
            step = dg = acc = nan
            if n >= 1:
                p = prev[a]
                dx, dy, dz = x - p[0], y - p[1], z - p[2]
                step = sqrt(dx * dx + dy * dy + dz * dz)
                dg = abs(g - p[GRIP])
            if n >= h + 1:
                o = ring[old][a]
                dx, dy, dz = vx - o[0], vy - o[1], vz - o[2]
                acc = sqrt(dx * dx + dy * dy + dz * dz) / dt
            ring[vslot][a] = (vx, vy, vz)
            c, (w0, w1, w2) = cen[a], wht[a]
            d0, d1, d2 = x - c[0], y - c[1], z - c[2]
            z0 = w0[0] * d0 + w0[1] * d1 + w0[2] * d2
            z1 = w1[0] * d0 + w1[1] * d1 + w1[2] * d2
            z2 = w2[0] * d0 + w2[1] * d1 + w2[2] * d2
            region = sqrt(z0 * z0 + z1 * z1 + z2 * z2)
            # tool speed, jump position, jump grasper, workspace x y z, then the learned rows
            rows.append((speed, step, dg, x, y, z, g, speed, acc, step, dg, region))
        self._Vk[...] = rows
        self._prev_l = kl
