"""The kinematic safety envelope: small named rules checked on every input sample.

Two kinds of rule, each reporting a value, its bound and a one-line explanation (`Verdict`):

- robot rules, configured from the arm models (`robots.load`) and `EnvelopeConfig`: joint
  position limits with a margin, joint velocity and acceleration limits, grasper (jaw) range
  — these need the joint stream and are skipped (value NaN, "skipped: no joint stream") when
  the input has none, as JIGSAWS logs do — plus tool-tip speed, sudden jumps of the tool
  position and the grasper angle per sample and a workspace box, which use the 19 kinematic
  variables (`twin.types`) alone;
- learned, context-specific rules (`gesture_*`): `Envelope.fit` learns, per gesture and arm,
  robust bounds (quantiles widened by a margin) of grasper angle, tool speed, tool
  acceleration, per-sample change of position and grasper, and the distance of the tool from
  the gesture's usual region (a robust ellipsoid around its median position; opt-in, see
  `DEFAULT_LEARNED`). The current gesture (estimated, or the truth for perfect boundaries)
  selects the bounds; a gesture the training data lacked (or "") uses the pooled bounds.

`Envelope.stream().step` (one sample, streaming; `monitors.envelope.stream`) and `Envelope.run`
(a whole stream) give bit-identical values, bounds and violations for the same kinematics
(tested): both run the compiled `monitors.envelope.kernel.envelope_step` on every sample. The fitted
`Envelope` never holds stream state. Rule names, configuration and result types live in
`monitors.envelope.rules` (re-exported here). A rule whose value is
not defined yet (the first samples of a stream: no previous sample, or fewer than the
acceleration lag) reports NaN and is not violated. Learned state lives in attributes ending in
`_` and round-trips through JSON (`to_dict` / `from_dict`), so it lives in monitor.json.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from monitors.envelope import robot_rows as envelope_robot
from monitors.envelope.kernel import TIME_BACK, envelope_run, new_state
from monitors.envelope.rules import (
    DEFAULT_LEARNED,
    LEARNED_FEATURES,
    LEARNED_RULES,
    POOLED,
    ROBOT_RULES,
    UNITS,
    EnvelopeConfig,
    EnvelopeError,
    EnvelopeResult,
    EnvelopeSample,
    Layout,
    RuleTable,
    Verdict,
    _arr,
    _nan_inf,
    is_prismatic,
)
from monitors.envelope.stream import EnvelopeStream
from robots import Robot, load
from twin.kinematics import Twin, kernel_array
from twin.types import GRIP, POS, VEL, Kinematics, Trajectory, gesture_key

__all__ = [
    "DEFAULT_LEARNED", "LEARNED_FEATURES", "LEARNED_RULES", "POOLED", "ROBOT_RULES", "UNITS",
    "Envelope", "EnvelopeConfig", "EnvelopeError", "EnvelopeResult", "EnvelopeSample",
    "EnvelopeStream", "Layout", "Verdict",
]  # fmt: skip


class Envelope:
    """The safety envelope of a set of arms, e.g. `Envelope({"left": "dvrk_psm"}, 30.0)`.

    `rate_hz` is the nominal input rate; it sets the acceleration lag and the jump bounds.
    """

    def __init__(
        self,
        robots_by_arm: Mapping[str, Robot | str],
        rate_hz: float,
        config: EnvelopeConfig | None = None,
    ) -> None:
        if not robots_by_arm:
            raise EnvelopeError("an envelope needs at least one arm")
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise EnvelopeError(f"rate_hz must be positive, got {rate_hz}")
        self.config = config or EnvelopeConfig()
        unknown = set(self.config.learned) - set(LEARNED_RULES)
        if unknown:
            raise EnvelopeError(f"unknown learned rule(s) {sorted(unknown)}; know {LEARNED_RULES}")
        self.robots = {a: r if isinstance(r, Robot) else load(r) for a, r in robots_by_arm.items()}
        self.arms = tuple(self.robots)
        self.rate_hz = float(rate_hz)
        nqs = {r.nq for r in self.robots.values()}
        if len(nqs) != 1:
            raise EnvelopeError(f"arms have different joint counts {sorted(nqs)}")
        self.nq = nqs.pop()
        enabled = set(ROBOT_RULES) | set(self.config.learned)
        self.table = RuleTable(self.robots, enabled)
        self.layout = Layout(self.nq)
        self.lag = max(1, round(self.config.accel_span_s * self.rate_hz))
        self._robot_bounds()
        self._init_learned()

    # ---- configuration -------------------------------------------------------------------

    def _robot_bounds(self) -> None:
        c, A, lay = self.config, len(self.arms), self.layout
        lo = np.full((A, self.table.block), -np.inf)
        hi = np.full((A, self.table.block), np.inf)
        for a, arm in enumerate(self.arms):
            r = self.robots[arm]
            prism = np.array([is_prismatic(r, j) for j in r.joint_names])
            vmax = np.where(prism, c.joint_velocity_prismatic, c.joint_velocity_revolute)
            amax = np.where(prism, c.joint_acceleration_prismatic, c.joint_acceleration_revolute)
            jp, jv, ja = lay.joint_position, lay.joint_velocity, lay.joint_acceleration
            lo[a, jp], hi[a, jp] = r.lower - c.joint_margin, r.upper + c.joint_margin
            lo[a, jv], hi[a, jv] = -vmax, vmax
            lo[a, ja], hi[a, ja] = -amax, amax
            if r.has_jaw:
                lo[a, lay.grasper_range] = r.jaw_lower - c.grasper_margin
                hi[a, lay.grasper_range] = r.jaw_upper + c.grasper_margin
            hi[a, lay.tool_speed] = c.tool_speed
            hi[a, lay.jump_position] = max(
                c.jump_position_floor, c.jump_position_speed / self.rate_hz
            )
            hi[a, lay.jump_grasper] = max(c.jump_grasper_floor, c.jump_grasper_speed / self.rate_hz)
            hi[a, lay.pose] = c.pose_jump_mm, c.pose_jump_deg
            hi[a, lay.tracking] = np.where(prism, c.tracking_prismatic, c.tracking_revolute)
            if c.workspace is not None and arm in c.workspace:
                box = np.asarray(c.workspace[arm], dtype=float)
                if box.shape != (2, 3) or np.any(box[0] > box[1]):
                    raise EnvelopeError(f"config workspace[{arm!r}]: expected [[lo xyz], [hi xyz]]")
                lo[a, lay.workspace], hi[a, lay.workspace] = box
        self._lo_robot, self._hi_robot = lo, hi

    def _init_learned(self) -> None:
        A = len(self.arms)
        self.gestures_: list[str] = [POOLED]
        self.lower_ = np.full((1, A, len(LEARNED_RULES)), -np.inf)
        self.upper_ = np.full((1, A, len(LEARNED_RULES)), np.inf)
        self.centroid_ = np.zeros((1, A, 3))
        self.whiten_ = np.zeros((1, A, 3, 3))
        self.workspace_: np.ndarray | None = None  # [A, 2, 3] learned box
        self.n_samples_: dict[str, int] = {}
        self._gindex = {POOLED: 0}
        self._learned_mask = np.array([r in self.config.learned for r in LEARNED_RULES])
        self._refresh()

    def _refresh(self) -> None:
        """Precompute the flat [G, R] bound tables (the streaming step only indexes them)."""
        self._gindex = {g: i for i, g in enumerate(self.gestures_)}
        lo, hi = self._bounds(np.arange(len(self.gestures_)))
        self._lo_tab = lo.reshape(len(self.gestures_), -1)
        self._hi_tab = hi.reshape(len(self.gestures_), -1)
        # what the streaming step compares with: NaN in disabled rows (never violated)
        self._lo_chk = np.where(self.table.enabled, self._lo_tab, np.nan)
        self._hi_chk = np.where(self.table.enabled, self._hi_tab, np.nan)
        # what the compiled kernel reads (monitors.envelope.kernel)
        self._check = np.ascontiguousarray(np.stack([self._lo_chk, self._hi_chk], 1))
        G, A = self.centroid_.shape[:2]
        self._geo = np.ascontiguousarray(
            np.concatenate([self.centroid_, self.whiten_.reshape(G, A, 9)], 2), dtype=float
        )
        lay = self.layout
        self._cols = np.array(
            [self.lag, lay.joint_position.start, lay.joint_velocity.start,
             lay.joint_acceleration.start, lay.grasper_range, lay.kin.start], dtype=np.int64,
        )  # fmt: skip

    @property
    def fitted(self) -> bool:
        return bool(self.n_samples_)

    # ---- features shared by fit, run and step --------------------------------------------

    def _kin_values(self, t: np.ndarray, K: np.ndarray) -> np.ndarray:
        """[N, A, 5] tool speed, accel, position change, grasper change and grasper (what
        `fit` learns from: the formulas of the kernel's rows, vectorised)."""
        N, h = len(t), self.lag
        out = np.full((N, K.shape[1], 5), np.nan)
        v = K[:, :, VEL]
        out[:, :, 0] = np.sqrt(
            v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]
        )
        if N > h + 1:
            dv = v[h + 1 :] - v[1:-h]
            dt = (t[h + 1 :] - t[1:-h])[:, None]
            n2 = dv[..., 0] * dv[..., 0] + dv[..., 1] * dv[..., 1] + dv[..., 2] * dv[..., 2]
            out[h + 1 :, :, 1] = np.sqrt(n2) / dt
        if N > 1:
            dp = K[1:, :, POS] - K[:-1, :, POS]
            out[1:, :, 2] = np.sqrt(
                dp[..., 0] * dp[..., 0] + dp[..., 1] * dp[..., 1] + dp[..., 2] * dp[..., 2]
            )
            out[1:, :, 3] = np.abs(K[1:, :, GRIP] - K[:-1, :, GRIP])
        out[:, :, 4] = K[:, :, GRIP]
        return out

    # ---- learning --------------------------------------------------------------------------

    def fit(
        self,
        data: Sequence[Kinematics | Trajectory],
        gestures: Sequence[np.ndarray] | None = None,
        exclude: Sequence[np.ndarray] | None = None,
    ) -> Envelope:
        """Learn per-gesture, per-arm bounds (and a workspace box) from fault-free streams.

        `data`: Kinematics (with `gestures`, one [N] label array each) or Trajectories (run
        through the twin; labels from `traj.gesture` unless given). Samples a Trajectory marks
        erroneous or under a fault are left out, so only fault-free motion shapes the bounds;
        `exclude` (one [N] bool array per stream, True = leave out) does the same for
        Kinematics, e.g. JIGSAWS frames labelled erroneous.
        """
        kins, labels, keep = self._fit_inputs(data, gestures)
        if exclude is not None:
            if len(exclude) != len(kins):
                raise EnvelopeError(f"fit: {len(exclude)} exclude masks for {len(kins)} streams")
            for i, (k, e) in enumerate(zip(keep, exclude, strict=True)):
                e = np.asarray(e, bool)
                if e.shape != k.shape:
                    raise EnvelopeError(
                        f"fit: stream {i}: exclude mask {e.shape}, {k.shape} samples"
                    )
                keep[i] = k & ~e
        feats, pos, lab = [], [], []
        for kin, g, k, d in zip(kins, labels, keep, _streams(data), strict=True):
            K = self._stack(kin)
            f = self._kin_values(np.asarray(kin.t, float), K)
            f[:, self._jaw_unknown(d), 3:] = np.nan  # no jaw measurement: no jaw features
            feats.append(f[k])
            pos.append(K[k][:, :, POS])
            lab.append(np.asarray(g)[k])
        F, P, G = np.concatenate(feats), np.concatenate(pos), np.concatenate(lab).astype(str)
        if len(F) == 0:
            raise EnvelopeError("fit: no fault-free samples to learn from")
        self._init_learned()
        names = sorted({g for g in G if g}, key=gesture_key)
        groups = [(POOLED, np.ones(len(G), bool))]
        for g in names:
            m = G == g
            if m.sum() >= self.config.min_samples:
                groups.append((g, m))
        A, R = len(self.arms), len(LEARNED_RULES)
        lo = np.full((len(groups), A, R), -np.inf)
        hi = np.full((len(groups), A, R), np.inf)
        cen = np.zeros((len(groups), A, 3))
        wht = np.zeros((len(groups), A, 3, 3))
        for gi, (_, m) in enumerate(groups):
            for a in range(A):
                lo[gi, a], hi[gi, a], cen[gi, a], wht[gi, a] = self._learn(F[m, a], P[m, a])
        self.gestures_ = [g for g, _ in groups]
        self.n_samples_ = {g: int(m.sum()) for g, m in groups}
        self.lower_, self.upper_, self.centroid_, self.whiten_ = lo, hi, cen, wht
        lo_b, hi_b = np.nanmin(P, axis=0), np.nanmax(P, axis=0)
        self.workspace_ = np.stack([lo_b, hi_b], 1) + np.array([-1.0, 1.0])[:, None] * (
            self.config.workspace_margin
        )
        self._refresh()
        return self

    def _learn(self, F: np.ndarray, P: np.ndarray):
        """Bounds of one gesture and arm: F [n, 5] features, P [n, 3] positions."""
        c = self.config
        q, fl = c.quantile, c.floors
        R = len(LEARNED_RULES)
        lo, hi = np.full(R, -np.inf), np.full(R, np.inf)
        g = F[:, 4][np.isfinite(F[:, 4])]
        if len(g):  # else the arm's jaw is unknown in all the data: no grasper bounds
            glo, ghi = np.quantile(g, 1 - q), np.quantile(g, q)
            spread = c.margin * (ghi - glo) + fl["grasper"]
            lo[0], hi[0] = glo - spread, ghi + spread
        for j, name in enumerate(LEARNED_FEATURES[1:], start=1):
            col = F[:, j - 1]  # F columns: speed, acceleration, position/grasper change
            col = col[np.isfinite(col)]
            per_sample = name in ("position_change", "grasper_change")
            floor = fl[name] / self.rate_hz if per_sample else fl[name]
            if len(col):
                hi[j] = np.quantile(col, q) * (1 + c.margin) + floor
        cen, wht = _robust_ellipsoid(P)
        d = P - cen
        z = d @ wht.T
        dist = np.sqrt((z * z).sum(1))
        hi[5] = np.quantile(dist, q) * (1 + c.margin) + fl["region"]
        return lo, hi, cen, wht

    def _fit_inputs(self, data, gestures):
        if isinstance(data, Kinematics | Trajectory):
            data = [data]
        if gestures is not None and len(gestures) != len(data):
            raise EnvelopeError(f"fit: {len(gestures)} label arrays for {len(data)} streams")
        kins, labels, keep = [], [], []
        for i, d in enumerate(data):
            if isinstance(d, Trajectory):
                kin = Twin({a: self.robots[a] for a in self.arms}).run(d)
                g = d.gesture if gestures is None else gestures[i]
                ok = np.ones(len(d), bool)
                if d.erroneous is not None:
                    ok &= ~np.asarray(d.erroneous, bool)
                if d.fault is not None:
                    ok &= np.asarray(d.fault).astype(str) == ""
            elif isinstance(d, Kinematics):
                kin, g, ok = d, None if gestures is None else gestures[i], np.ones(len(d), bool)
            else:
                raise EnvelopeError(f"fit: stream {i} is a {type(d).__name__}, not Kinematics")
            if g is None:
                g = np.full(len(kin), "", dtype=object)
            if len(g) != len(kin):
                raise EnvelopeError(f"fit: stream {i} has {len(g)} labels for {len(kin)} samples")
            kins.append(kin)
            labels.append(np.asarray(g).astype(str))
            keep.append(ok)
        return kins, labels, keep

    # ---- evaluation ------------------------------------------------------------------------

    def _stack(self, kin: Kinematics, check: bool = True) -> np.ndarray:
        """[N, A, 19] of the envelope's arms; `check`: EnvelopeError at a non-finite value
        (`run` leaves that to the kernel)."""
        missing = [a for a in self.arms if a not in kin.arms]
        if missing:
            raise EnvelopeError(f"kinematics lack arm(s) {missing} (have {sorted(kin.arms)})")
        K = np.ascontiguousarray(
            np.stack([np.asarray(kin.arms[a], dtype=float) for a in self.arms], 1)
        )
        if check and not np.isfinite(K).all():
            i, a, j = np.argwhere(~np.isfinite(K))[0]
            raise EnvelopeError(f"arm {self.arms[a]!r}, sample {i}: non-finite kinematics [{j}]")
        return K

    def _gesture_index(self, gestures: np.ndarray) -> np.ndarray:
        """Per sample the index of its gesture's bounds (0: pooled), looked up once per run
        of equal labels (gestures hold for many samples)."""
        g = np.asarray(gestures)
        if g.dtype.kind != "U":
            g = g.astype(str)
        if not len(g):
            return np.zeros(0, dtype=np.int64)
        starts = np.concatenate([[0], np.flatnonzero(g[1:] != g[:-1]) + 1])
        gi = self._gindex
        idx = np.array([gi.get(str(x), 0) for x in g[starts]], dtype=np.int64)
        return np.repeat(idx, np.diff(np.append(starts, len(g))))

    def _bounds(self, gidx: np.ndarray):
        """[n, A, B] lower/upper bounds for gesture indices gidx [n]."""
        lo = np.broadcast_to(self._lo_robot, (len(gidx),) + self._lo_robot.shape).copy()
        hi = np.broadcast_to(self._hi_robot, lo.shape).copy()
        if self.workspace_ is not None:
            for a, arm in enumerate(self.arms):
                if self.config.workspace is None or arm not in self.config.workspace:
                    lo[:, a, self.layout.workspace] = self.workspace_[a, 0]
                    hi[:, a, self.layout.workspace] = self.workspace_[a, 1]
        m = self._learned_mask
        L = self.layout.learned
        lo[:, :, L] = np.where(m, self.lower_[gidx], -np.inf)
        hi[:, :, L] = np.where(m, self.upper_[gidx], np.inf)
        return lo, hi

    def run(
        self,
        kin: Kinematics,
        traj: Trajectory | None = None,
        gestures: np.ndarray | Sequence[str] | None = None,
    ) -> EnvelopeResult:
        """The envelope over a whole stream. `traj` gives the joint stream (None: joint rules
        skipped); `gestures` [N] selects the learned bounds (None: the pooled bounds). The
        compiled `envelope_step` runs on every sample, as the stream does."""
        t = kernel_array(kin.t)
        N, A = len(t), len(self.arms)
        K = self._stack(kin, check=False)
        g = np.full(N, "") if gestures is None else np.asarray(gestures)
        g = g.astype(str)  # a copy of its own, whatever the caller's array (str or object)
        if len(g) != N:
            raise EnvelopeError(f"{len(g)} gesture labels for {N} samples")
        gidx = self._gesture_index(g)
        if traj is not None:
            Q, J = self._joints(traj, N)
        else:
            Q, J = np.zeros((N, A, self.nq)), np.zeros((N, A))
        V = np.empty((N, A, self.table.block))
        viol = np.empty((N, A * self.table.block), dtype=bool)
        ring, count = new_state(self.lag, A, self.nq)
        i, code = envelope_run(
            t, K, Q, J, traj is not None, gidx, ring, count, self._cols, self._check, self._geo,
            V, viol,
        )  # fmt: skip
        if i >= 0:
            self._raise(i, code, t, K)
        V = V.reshape(N, -1)
        if traj is not None:
            self._rare_rows(traj, K, V.reshape(N, A, -1), viol, gidx)
        return EnvelopeResult(self.table, V, viol, g, gidx, self._lo_tab, self._hi_tab)

    def _rare_rows(self, traj: Trajectory, K, V: np.ndarray, viol: np.ndarray, gidx) -> None:
        """The rows of real recordings (robot pose, setpoints) and unknown jaws, in place."""
        lay, A = self.layout, len(self.arms)
        unknown = np.flatnonzero(self._jaw_unknown(traj))
        arms = traj.arms.values()
        if not unknown.size and all(j.measured_pose is None and j.setpoint_q is None for j in arms):
            return  # simulated logs: those rows stay NaN and unviolated
        V[:, :, lay.pose], V[:, :, lay.tracking] = envelope_robot.rows(
            self.robots, self.arms, traj, K, self.config
        )
        V[:, unknown[:, None], lay.jaw] = np.nan  # an arm whose jaw is unknown: skipped
        flat = V.reshape(len(V), -1)
        cols = np.zeros(self.table.block, bool)
        cols[lay.pose], cols[lay.tracking], cols[lay.jaw] = True, True, True
        cols = np.flatnonzero(np.tile(cols, A))
        lo, hi = self._lo_chk[gidx][:, cols], self._hi_chk[gidx][:, cols]
        viol[:, cols] = (flat[:, cols] < lo) | (flat[:, cols] > hi)

    def _raise(self, i: int, code: int, t: np.ndarray, K: np.ndarray) -> None:
        """The error of the kernel's first failed sample i, naming what was wrong."""
        if code == TIME_BACK:
            raise EnvelopeError(f"sample {i}: time {t[i]} does not increase")
        bad = np.argwhere(~np.isfinite(K[i]))
        if len(bad):
            a, j = bad[0]
            raise EnvelopeError(f"arm {self.arms[a]!r}, sample {i}: non-finite kinematics [{j}]")
        raise EnvelopeError(f"sample {i}: non-finite time {t[i]}")

    def _joints(self, traj: Trajectory, N: int) -> tuple[np.ndarray, np.ndarray]:
        if len(traj) != N:
            raise EnvelopeError(f"trajectory has {len(traj)} samples, kinematics {N}")
        Q = np.empty((N, len(self.arms), self.nq))
        J = np.empty((N, len(self.arms)))
        for a, arm in enumerate(self.arms):
            if arm not in traj.arms:
                raise EnvelopeError(f"trajectory has no arm {arm!r} (has {sorted(traj.arms)})")
            q = np.asarray(traj.arms[arm].q, dtype=float)
            if q.shape != (N, self.nq):
                raise EnvelopeError(f"arm {arm!r}: joints {q.shape}, expected ({N}, {self.nq})")
            Q[:, a], J[:, a] = q, traj.arms[arm].jaw
        bad = np.argwhere(~(np.isfinite(Q).all(2) & np.isfinite(J)))
        if len(bad):
            i, a = bad[0]
            raise EnvelopeError(f"arm {self.arms[a]!r}, sample {i}: non-finite joint value")
        return Q, J

    def _jaw_unknown(self, d: Kinematics | Trajectory | None) -> np.ndarray:
        """[A] bool: the arm's jaw is unknown in this stream (`ArmJoints.jaw_known` False)."""
        arms = d.arms if isinstance(d, Trajectory) else {}
        return np.array([arm in arms and not arms[arm].jaw_known for arm in self.arms])

    # ---- streaming -------------------------------------------------------------------------

    def stream(self) -> EnvelopeStream:
        """Fresh per-stream state; its `step(t, kin, q, jaw, gesture)` streams one sample."""
        return EnvelopeStream(self)

    # ---- serialisation ---------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable configuration and learned state (for monitor.json)."""
        return {
            "robots": {a: r.name for a, r in self.robots.items()},
            "rate_hz": self.rate_hz,
            "config": self.config.to_dict(),
            "gestures_": list(self.gestures_),
            "n_samples_": dict(self.n_samples_),
            "lower_": _nan_inf(self.lower_.tolist()),
            "upper_": _nan_inf(self.upper_.tolist()),
            "centroid_": self.centroid_.tolist(),
            "whiten_": self.whiten_.tolist(),
            "workspace_": None if self.workspace_ is None else self.workspace_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Envelope:
        """Rebuild from `to_dict()` output; EnvelopeError names a missing or bad key."""
        try:
            env = cls(d["robots"], float(d["rate_hz"]), EnvelopeConfig.from_dict(d["config"]))
            A, R = len(env.arms), len(LEARNED_RULES)
            G = len(d["gestures_"])
            lo, hi = _arr(d["lower_"]), _arr(d["upper_"])
            cen, wht = _arr(d["centroid_"]), _arr(d["whiten_"])
        except KeyError as e:
            raise EnvelopeError(f"envelope state: missing key {e}") from None
        except (TypeError, ValueError) as e:
            raise EnvelopeError(f"envelope state: {e}") from None
        for name, x, shape in (
            ("lower_", lo, (G, A, R)),
            ("upper_", hi, (G, A, R)),
            ("centroid_", cen, (G, A, 3)),
            ("whiten_", wht, (G, A, 3, 3)),
        ):
            if x.shape != shape:
                raise EnvelopeError(f"envelope state {name!r}: shape {x.shape}, expected {shape}")
        env.gestures_ = [str(g) for g in d["gestures_"]]
        env.n_samples_ = {str(k): int(v) for k, v in d.get("n_samples_", {}).items()}
        env.lower_, env.upper_, env.centroid_, env.whiten_ = lo, hi, cen, wht
        ws = d.get("workspace_")
        env.workspace_ = None if ws is None else _arr(ws)
        env._refresh()
        return env


def _streams(data: Any) -> list[Any]:
    return [data] if isinstance(data, Kinematics | Trajectory) else list(data)


def _robust_ellipsoid(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, whitening W): median centre, covariance of the 90% nearest points, so that
    ||W (p - centre)|| is a Mahalanobis-like distance that outliers barely move."""
    cen = np.median(P, axis=0)
    r = np.linalg.norm(P - cen, axis=1)
    core = P[r <= np.quantile(r, 0.9)] if len(P) >= 10 else P
    cov = np.cov(core.T) if len(core) > 3 else np.zeros((3, 3))
    # Regularise: a gesture that barely moves along an axis must not give infinite distances.
    cov = np.atleast_2d(cov) + np.eye(3) * max(1e-8, 1e-3 * float(np.trace(np.atleast_2d(cov))))
    evals, evecs = np.linalg.eigh(cov)
    wht = (evecs / np.sqrt(evals)).T  # W^T W = cov^-1
    return cen, wht
