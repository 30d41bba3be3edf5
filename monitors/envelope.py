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

`Envelope.step` (one sample, streaming) and `Envelope.run` (a whole stream, vectorised) give
bit-identical values, bounds and violations for the same kinematics (tested): both evaluate
the same IEEE operations in the same order. A rule whose value is
not defined yet (the first samples of a stream: no previous sample, or fewer than the
acceleration lag) reports NaN and is not violated. Learned state lives in attributes ending in
`_` and round-trips through JSON (`to_dict` / `from_dict`), so it lives in monitor.json.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from robots import Robot, load
from robots.errors import InputError
from twin.types import GRIP, N_KIN, POS, VEL, Kinematics, Trajectory

ROBOT_RULES = (
    "joint_position",
    "joint_velocity",
    "joint_acceleration",
    "grasper_range",
    "tool_speed",
    "jump_position",
    "jump_grasper",
    "workspace",
)
LEARNED_FEATURES = ("grasper", "speed", "acceleration", "position_change", "grasper_change")
LEARNED_RULES = tuple(f"gesture_{f}" for f in LEARNED_FEATURES) + ("gesture_region",)
# The region rule is opt-in: it needs the same set-up (base frames, task layout) in training
# and use; on simulated Block Transfer, whose layout is drawn per demo, it fired on 6 % of
# fault-free held-out samples (docs/monitor.md).
DEFAULT_LEARNED = LEARNED_RULES[:-1]
POOLED = "*"  # key of the bounds pooled over all gestures
UNITS = {  # joint rules: the joint's unit (rad or m) followed by this suffix
    "joint_position": "",
    "joint_velocity": "/s",
    "joint_acceleration": "/s^2",
    "grasper_range": "rad",
    "tool_speed": "m/s",
    "jump_position": "m",
    "jump_grasper": "rad",
    "workspace": "m",
    "gesture_grasper": "rad",
    "gesture_speed": "m/s",
    "gesture_acceleration": "m/s^2",
    "gesture_position_change": "m",
    "gesture_grasper_change": "rad",
    "gesture_region": "sigma",
}


class EnvelopeError(InputError):
    """Input or configuration the envelope cannot use; the message names arm/sample/key."""


@dataclass(frozen=True)
class EnvelopeConfig:
    """Bounds of the robot rules and settings of the learned rules (SI units).

    Defaults are chosen not to fire on normal motion (see docs/monitor.md for sources):
    the Raven II software's 3 rad/s joint velocity limit is kept for revolute joints; its
    1 rad/s^2 acceleration limit is not (a 0.1 rad, 1 Hz sinusoid already reaches 4 rad/s^2),
    so revolute joints get 50 rad/s^2, measured as a second difference over `accel_span_s`.
    Per-sample jump bounds are max(floor, speed * sample period): 2 cm and 1.5 rad at 30 Hz,
    1 mm and 0.045 rad at 1 kHz (JIGSAWS' largest recorded per-frame tool step is 1.6 cm).
    """

    joint_margin: float = 0.01  # tolerance outside the URDF limits (negative: warn inside)
    joint_velocity_revolute: float = 3.0  # rad/s (Raven II software)
    joint_velocity_prismatic: float = 0.5  # m/s
    joint_acceleration_revolute: float = 50.0  # rad/s^2
    joint_acceleration_prismatic: float = 5.0  # m/s^2
    accel_span_s: float = 0.01  # lag of the acceleration differences (>= 1 sample)
    grasper_margin: float = 0.02  # rad outside the jaw limits
    tool_speed: float = 1.0  # m/s
    jump_position_speed: float = 0.6  # m/s equivalent of the per-sample position jump bound
    jump_position_floor: float = 0.001  # m
    jump_grasper_speed: float = 45.0  # rad/s equivalent of the per-sample grasper jump bound
    jump_grasper_floor: float = 0.02  # rad
    workspace: Mapping[str, Sequence[Sequence[float]]] | None = None  # {arm: [[lo xyz], [hi]]}
    workspace_margin: float = 0.02  # m added around a learned workspace box
    # learned rules
    learned: tuple[str, ...] = DEFAULT_LEARNED
    quantile: float = 0.995  # upper quantile (lower = 1 - quantile for the grasper range)
    margin: float = 0.25  # widen bounds by this fraction of the learned spread
    # Added to each learned bound; the per-sample changes' floors are per second (m/s, rad/s)
    # and divided by the rate: 0.5 mm / 0.01 rad per sample at 30 Hz, 15 um / 0.3 mrad at 1 kHz.
    floors: Mapping[str, float] = field(
        default_factory=lambda: {
            "grasper": 0.05,
            "speed": 0.005,
            "acceleration": 0.05,
            "position_change": 0.015,
            "grasper_change": 0.3,
            "region": 0.5,
        }
    )
    min_samples: int = 20  # fewer samples of a gesture: use the pooled bounds

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["learned"] = list(self.learned)
        d["floors"] = dict(self.floors)
        d["workspace"] = (
            None
            if self.workspace is None
            else {a: [list(map(float, b)) for b in box] for a, box in self.workspace.items()}
        )
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EnvelopeConfig:
        d = dict(d)
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise EnvelopeError(f"envelope config: unknown key(s) {sorted(unknown)}")
        if "learned" in d:
            d["learned"] = tuple(d["learned"])
        return cls(**d)


@dataclass(frozen=True)
class Verdict:
    """One rule on one arm at one sample. `bound` is the side that applies (nearer/violated)."""

    rule: str
    arm: str
    value: float
    bound: float
    violated: bool
    explanation: str
    item: str = ""  # joint name or axis for per-joint / per-axis rules


@dataclass(frozen=True)
class _Row:
    rule: str
    arm: str
    item: str
    unit: str


def _block(joint_names: Sequence[str], prismatic: Sequence[bool]) -> list[tuple[str, str, str]]:
    """(rule, item, unit) of one arm's rows, in the order of the value vector."""
    rows = []
    for rule in ("joint_position", "joint_velocity", "joint_acceleration"):
        rows += [
            (rule, j, ("m" if p else "rad") + UNITS[rule])
            for j, p in zip(joint_names, prismatic, strict=True)
        ]
    rows += [("grasper_range", "", ""), ("tool_speed", "", ""), ("jump_position", "", "")]
    rows += [("jump_grasper", "", ""), ("workspace", "x", ""), ("workspace", "y", "")]
    rows += [("workspace", "z", "")] + [(r, "", "") for r in LEARNED_RULES]
    return [(r, i, u or UNITS[r]) for r, i, u in rows]


def _explain(row: _Row, value: float, lo: float, hi: float, gesture: str) -> tuple[float, str]:
    """(applicable bound, one-line explanation) for one row."""
    what = f"{row.rule}{'[' + row.item + ']' if row.item else ''} ({row.arm})"
    unit = row.unit
    if math.isnan(value):
        if row.rule.startswith("joint_") or row.rule == "grasper_range":
            why = "no joint stream (e.g. JIGSAWS) or too few samples yet"
        else:
            why = "too few samples yet"
        return (hi if math.isfinite(hi) else lo), f"{what}: skipped: {why}"
    ctx = f" in gesture {gesture}" if row.rule.startswith("gesture_") and gesture else ""
    if value > hi:
        return hi, f"{what}: {value:.4g} {unit} above upper bound {hi:.4g}{ctx}"
    if value < lo:
        return lo, f"{what}: {value:.4g} {unit} below lower bound {lo:.4g}{ctx}"
    bound = hi if (not math.isfinite(lo) or hi - value <= value - lo) else lo
    if not math.isfinite(bound):
        return bound, f"{what}: {value:.4g} {unit}, no bound (not fitted / disabled)"
    return bound, f"{what}: {value:.4g} {unit} within [{lo:.4g}, {hi:.4g}]{ctx}"


class _Table:
    """Rows (rule, arm, item) shared by the streaming and batch results."""

    def __init__(self, robots_by_arm: Mapping[str, Robot], enabled: set[str]) -> None:
        self.rows = []
        for arm, robot in robots_by_arm.items():
            prismatic = [_is_prismatic(robot, j) for j in robot.joint_names]
            block = _block(robot.joint_names, prismatic)
            self.rows += [_Row(r, arm, i, u) for r, i, u in block]
        self.block = len(block)
        self.enabled = np.array([r.rule in enabled for r in self.rows])

    def verdicts(self, v, lo, hi, gesture: str, only_violated: bool) -> list[Verdict]:
        out = []
        viol = (v < lo) | (v > hi)
        for k in (
            np.flatnonzero(self.enabled & viol) if only_violated else np.flatnonzero(self.enabled)
        ):
            row = self.rows[k]
            bound, text = _explain(row, float(v[k]), float(lo[k]), float(hi[k]), gesture)
            out.append(
                Verdict(row.rule, row.arm, float(v[k]), bound, bool(viol[k]), text, row.item)
            )
        return out

    def explanation(self, k: int, v, lo, hi, gesture: str) -> str:
        """Row k's one-line explanation (what its Verdict would say), built alone."""
        return _explain(self.rows[k], float(v[k]), float(lo[k]), float(hi[k]), gesture)[1]


@dataclass(frozen=True)
class EnvelopeSample:
    """The envelope at one sample: values/lower/upper/violated over the table's rows."""

    table: _Table
    values: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    violated: np.ndarray
    gesture: str = ""

    @property
    def any(self) -> bool:
        return bool(self.violated.any())

    def verdicts(self) -> list[Verdict]:
        """Every enabled rule's verdict (explanations are built only when asked for)."""
        return self.table.verdicts(self.values, self.lower, self.upper, self.gesture, False)

    def violations(self) -> list[Verdict]:
        return self.table.verdicts(self.values, self.lower, self.upper, self.gesture, True)

    def first_violation(self) -> str | None:
        """The first violated rule's explanation (table order), None when all hold."""
        if not self.violated.any():
            return None
        viol = self.table.enabled & ((self.values < self.lower) | (self.values > self.upper))
        k = int(np.flatnonzero(viol)[0])  # the verdicts' order: only the first is built
        return self.table.explanation(k, self.values, self.lower, self.upper, self.gesture)


@dataclass(frozen=True)
class EnvelopeResult:
    """The envelope over a stream: [N, R] values/lower/upper/violated."""

    table: _Table
    values: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    violated: np.ndarray
    gestures: np.ndarray

    @property
    def any(self) -> np.ndarray:
        """[N] bool: some rule violated at that sample."""
        return self.violated.any(axis=1)

    def columns(self, rule: str, arm: str | None = None) -> np.ndarray:
        """Row indices of a rule (optionally of one arm); EnvelopeError for an unknown rule."""
        if rule not in ROBOT_RULES + LEARNED_RULES:
            raise EnvelopeError(f"unknown rule {rule!r}; rules: {ROBOT_RULES + LEARNED_RULES}")
        return np.array(
            [k for k, r in enumerate(self.table.rows) if r.rule == rule and arm in (None, r.arm)],
            dtype=int,
        )

    def rule_violated(self, rule: str, arm: str | None = None) -> np.ndarray:
        """[N] bool: the rule (any item, the arm or any arm) violated at that sample."""
        return self.violated[:, self.columns(rule, arm)].any(axis=1)

    def first_violations(self) -> list[str | None]:
        """Per sample, the first violated rule's explanation or None (fusion's `violation`);
        explanations are built only at violated samples."""
        out: list[str | None] = [None] * len(self.values)
        idx = np.flatnonzero(self.any)
        if not len(idx):
            return out
        V, L, H = self.values[idx], self.lower[idx], self.upper[idx]
        first = (self.table.enabled & ((V < L) | (V > H))).argmax(axis=1)
        for j, (i, k) in enumerate(zip(idx.tolist(), first.tolist(), strict=True)):
            g = str(self.gestures[i]) if len(self.gestures) else ""
            out[i] = self.table.explanation(k, V[j], L[j], H[j], g)
        return out

    def sample(self, i: int) -> EnvelopeSample:
        g = str(self.gestures[i]) if len(self.gestures) else ""
        return EnvelopeSample(
            self.table, self.values[i], self.lower[i], self.upper[i], self.violated[i], g
        )


def _nan_inf(x: Any) -> Any:
    """JSON-safe nested lists: +-inf -> "inf"/"-inf" strings."""
    if isinstance(x, list):
        return [_nan_inf(v) for v in x]
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def _arr(x: Any) -> np.ndarray:
    def conv(v):
        if isinstance(v, list):
            return [conv(u) for u in v]
        return float(v)

    return np.array(conv(x), dtype=float)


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
        self.table = _Table(self.robots, enabled)
        self.lag = max(1, round(self.config.accel_span_s * self.rate_hz))
        self._robot_bounds()
        self._init_learned()
        self.reset()

    # ---- configuration -------------------------------------------------------------------

    def _robot_bounds(self) -> None:
        c, A, nq = self.config, len(self.arms), self.nq
        lo = np.full((A, self.table.block), -np.inf)
        hi = np.full((A, self.table.block), np.inf)
        for a, arm in enumerate(self.arms):
            r = self.robots[arm]
            prism = np.array([_is_prismatic(r, j) for j in r.joint_names])
            vmax = np.where(prism, c.joint_velocity_prismatic, c.joint_velocity_revolute)
            amax = np.where(prism, c.joint_acceleration_prismatic, c.joint_acceleration_revolute)
            lo[a, 0:nq], hi[a, 0:nq] = r.lower - c.joint_margin, r.upper + c.joint_margin
            lo[a, nq : 2 * nq], hi[a, nq : 2 * nq] = -vmax, vmax
            lo[a, 2 * nq : 3 * nq], hi[a, 2 * nq : 3 * nq] = -amax, amax
            if r.has_jaw:
                lo[a, 3 * nq] = r.jaw_lower - c.grasper_margin
                hi[a, 3 * nq] = r.jaw_upper + c.grasper_margin
            hi[a, 3 * nq + 1] = c.tool_speed
            hi[a, 3 * nq + 2] = max(c.jump_position_floor, c.jump_position_speed / self.rate_hz)
            hi[a, 3 * nq + 3] = max(c.jump_grasper_floor, c.jump_grasper_speed / self.rate_hz)
            if c.workspace is not None and arm in c.workspace:
                box = np.asarray(c.workspace[arm], dtype=float)
                if box.shape != (2, 3) or np.any(box[0] > box[1]):
                    raise EnvelopeError(f"config workspace[{arm!r}]: expected [[lo xyz], [hi xyz]]")
                lo[a, 3 * nq + 4 : 3 * nq + 7], hi[a, 3 * nq + 4 : 3 * nq + 7] = box
        self._lo_robot, self._hi_robot = lo, hi
        self._ws = 3 * nq + 4  # first workspace column
        self._learned0 = 3 * nq + 7  # first learned column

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
        self._cen_l, self._wht_l = self.centroid_.tolist(), self.whiten_.tolist()

    @property
    def fitted(self) -> bool:
        return bool(self.n_samples_)

    # ---- features shared by fit, run and step --------------------------------------------

    def _kin_values(self, t: np.ndarray, K: np.ndarray) -> np.ndarray:
        """[N, A, 5] tool speed, accel, position change, grasper change and grasper; batch."""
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

    def _region(self, P: np.ndarray, gidx: np.ndarray) -> np.ndarray:
        """[N, A] whitened distance of positions P [N, A, 3] from the selected centroids."""
        d = P - self.centroid_[gidx]
        w = self.whiten_[gidx]
        z = [
            w[..., i, 0] * d[..., 0] + w[..., i, 1] * d[..., 1] + w[..., i, 2] * d[..., 2]
            for i in range(3)
        ]
        return np.sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])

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
        for kin, g, k in zip(kins, labels, keep, strict=True):
            K = self._stack(kin)
            f = self._kin_values(np.asarray(kin.t, float), K)
            feats.append(f[k])
            pos.append(K[k][:, :, POS])
            lab.append(np.asarray(g)[k])
        F, P, G = np.concatenate(feats), np.concatenate(pos), np.concatenate(lab).astype(str)
        if len(F) == 0:
            raise EnvelopeError("fit: no fault-free samples to learn from")
        self._init_learned()
        names = sorted({g for g in G if g}, key=_gesture_key)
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
        g = F[:, 4]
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
        from twin.kinematics import Twin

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

    def _stack(self, kin: Kinematics) -> np.ndarray:
        missing = [a for a in self.arms if a not in kin.arms]
        if missing:
            raise EnvelopeError(f"kinematics lack arm(s) {missing} (have {sorted(kin.arms)})")
        K = np.stack([np.asarray(kin.arms[a], dtype=float) for a in self.arms], 1)
        bad = np.argwhere(~np.isfinite(K))
        if len(bad):
            i, a, j = bad[0]
            raise EnvelopeError(f"arm {self.arms[a]!r}, sample {i}: non-finite kinematics [{j}]")
        return K

    def _gesture_index(self, gestures: np.ndarray) -> np.ndarray:
        gi = self._gindex
        return np.array([gi.get(str(g), 0) for g in gestures], dtype=int)

    def _bounds(self, gidx: np.ndarray):
        """[n, A, B] lower/upper bounds for gesture indices gidx [n]."""
        lo = np.broadcast_to(self._lo_robot, (len(gidx),) + self._lo_robot.shape).copy()
        hi = np.broadcast_to(self._hi_robot, lo.shape).copy()
        if self.workspace_ is not None:
            for a, arm in enumerate(self.arms):
                if self.config.workspace is None or arm not in self.config.workspace:
                    lo[:, a, self._ws : self._ws + 3] = self.workspace_[a, 0]
                    hi[:, a, self._ws : self._ws + 3] = self.workspace_[a, 1]
        m = self._learned_mask
        L = self._learned0
        lo[:, :, L:] = np.where(m, self.lower_[gidx], -np.inf)
        hi[:, :, L:] = np.where(m, self.upper_[gidx], np.inf)
        return lo, hi

    def run(
        self,
        kin: Kinematics,
        traj: Trajectory | None = None,
        gestures: np.ndarray | Sequence[str] | None = None,
    ) -> EnvelopeResult:
        """The envelope over a whole stream. `traj` gives the joint stream (None: joint rules
        skipped); `gestures` [N] selects the learned bounds (None: the pooled bounds)."""
        t = np.asarray(kin.t, dtype=float)
        N, A, nq, h = len(t), len(self.arms), self.nq, self.lag
        K = self._stack(kin)
        g = np.full(N, "", dtype=object) if gestures is None else np.asarray(gestures, object)
        if len(g) != N:
            raise EnvelopeError(f"{len(g)} gesture labels for {N} samples")
        gidx = self._gesture_index(g)
        V = np.full((N, A, self.table.block), np.nan)
        if traj is not None:
            Q, J = self._joints(traj, N)
            V[:, :, 0:nq] = Q
            if N > 1:
                V[1:, :, nq : 2 * nq] = (Q[1:] - Q[:-1]) / (t[1:] - t[:-1])[:, None, None]
            if N > 2 * h:
                vh = (Q[h:] - Q[:-h]) / (t[h:] - t[:-h])[:, None, None]
                dt2 = 0.5 * (t[2 * h :] - t[: -2 * h])[:, None, None]
                V[2 * h :, :, 2 * nq : 3 * nq] = (vh[h:] - vh[:-h]) / dt2
            V[:, :, 3 * nq] = J
        f = self._kin_values(t, K)
        V[:, :, 3 * nq + 1] = f[:, :, 0]
        V[:, :, 3 * nq + 2] = f[:, :, 2]
        V[:, :, 3 * nq + 3] = f[:, :, 3]
        V[:, :, self._ws : self._ws + 3] = K[:, :, POS]
        L = self._learned0
        V[:, :, L : L + 5] = f[:, :, [4, 0, 1, 2, 3]]
        V[:, :, L + 5] = self._region(K[:, :, POS], gidx)
        lo, hi = self._lo_tab[gidx], self._hi_tab[gidx]
        V = V.reshape(N, -1)
        viol = ((V < lo) | (V > hi)) & self.table.enabled
        return EnvelopeResult(self.table, V, lo, hi, viol, np.asarray(g).astype(str))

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

    # ---- streaming -------------------------------------------------------------------------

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
        # kinematic + workspace + learned rows (3 nq + 1 to the end)
        self._Vq, self._Vv = V[:, 0:nq], V[:, nq : 2 * nq]
        self._Va, self._Vk = V[:, 2 * nq : 3 * nq], V[:, 3 * nq + 1 :]
        self._zk = np.zeros(A * N_KIN)  # x . 0 is NaN unless every x is finite
        self._zq = np.zeros(A * nq)
        self._g_last: str | None = None

    def step(
        self,
        t: float,
        kin_by_arm: Mapping[str, np.ndarray],
        q_by_arm: Mapping[str, np.ndarray] | None = None,
        jaw_by_arm: Mapping[str, float] | None = None,
        gesture: str | None = None,
    ) -> EnvelopeSample:
        """One sample: {arm: 19 variables}, optionally joints and jaw; the current gesture."""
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
        h, nq, L2 = self.lag, self.nq, 2 * self.lag + 1
        Qr, T, V = self._q, self._t, self._V
        for a, arm in enumerate(self.arms):
            try:
                Qr[slot, a] = q_by_arm[arm]
                V[a, 3 * nq] = jaw_by_arm[arm] if jaw_by_arm is not None else np.nan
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


def _is_prismatic(robot: Robot, joint: str) -> bool:
    m = robot.model
    return m.joints[m.getJointId(joint)].shortname().startswith("JointModelP")


def _gesture_key(g: str) -> tuple[int, str]:
    return (int(g[1:]), g) if g[:1] == "G" and g[1:].isdigit() else (10**6, g)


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
