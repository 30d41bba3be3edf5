"""The envelope's rule vocabulary: rule names and units, `EnvelopeConfig`, the named column
layout of one arm's value block (`Layout`), the rows table, and the per-sample / per-stream
results (`Verdict`, `EnvelopeSample`, `EnvelopeResult`). `monitors.envelope.envelope` computes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from robots import Robot
from robots.errors import InputError

ROBOT_RULES = (
    "joint_position",
    "joint_velocity",
    "joint_acceleration",
    "grasper_range",
    "tool_speed",
    "jump_position",
    "jump_grasper",
    "workspace",
    "pose_consistency",
    "tracking_error",
)
# rules that read the jaw: skipped (value NaN) for an arm whose jaw is unknown
JAW_RULES = ("grasper_range", "jump_grasper", "gesture_grasper", "gesture_grasper_change")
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
    "pose_consistency": "",  # per item: position mm, orientation deg
    "tracking_error": "",  # the joint's unit
    "gesture_grasper": "rad",
    "gesture_speed": "m/s",
    "gesture_acceleration": "m/s^2",
    "gesture_position_change": "m",
    "gesture_grasper_change": "rad",
    "gesture_region": "sigma",
}


class EnvelopeError(InputError):
    """Input or configuration the envelope cannot use; the message names arm/sample/key."""


class Layout:
    """Columns of one arm's value block: joint positions, velocities, accelerations (nq each),
    the grasper range, tool speed, position and grasper jumps, workspace x y z, then the
    learned rules (`LEARNED_RULES` order). `kin` spans every column computed from the 19
    kinematic variables alone (tool speed to the end)."""

    def __init__(self, nq: int) -> None:
        self.nq = nq
        self.joint_position = slice(0, nq)
        self.joint_velocity = slice(nq, 2 * nq)
        self.joint_acceleration = slice(2 * nq, 3 * nq)
        self.grasper_range = 3 * nq
        self.tool_speed = 3 * nq + 1
        self.jump_position = 3 * nq + 2
        self.jump_grasper = 3 * nq + 3
        self.workspace = slice(3 * nq + 4, 3 * nq + 7)
        self.learned0 = 3 * nq + 7
        self.learned = slice(self.learned0, self.learned0 + len(LEARNED_RULES))
        self.kin = slice(self.tool_speed, self.learned.stop)
        self.pose = slice(self.learned.stop, self.learned.stop + 2)
        self.tracking = slice(self.pose.stop, self.pose.stop + nq)
        self.block = self.tracking.stop
        self.jaw = [self.grasper_range, self.jump_grasper, self.learned0, self.learned0 + 4]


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
    # robot checks of real recordings (docs/rosbag.md): bounds on the rise of the pose
    # residual over its baseline, fitted on each recording's first seconds, and on
    # |setpoint - measured| per joint; a value is the smallest of the last `robot_check_hold`
    pose_jump_mm: float = 3.0
    pose_jump_deg: float = 3.0
    pose_fit_seconds: float = 2.0
    tracking_revolute: float = 0.1  # rad
    tracking_prismatic: float = 0.005  # m
    robot_check_hold: int = 3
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
    rows += [("pose_consistency", "position", "mm"), ("pose_consistency", "orientation", "deg")]
    rows += [
        ("tracking_error", j, "m" if p else "rad")
        for j, p in zip(joint_names, prismatic, strict=True)
    ]
    return [(r, i, u or UNITS[r]) for r, i, u in rows]


def _explain(row: _Row, value: float, lo: float, hi: float, gesture: str) -> tuple[float, str]:
    """(applicable bound, one-line explanation) for one row."""
    what = f"{row.rule}{'[' + row.item + ']' if row.item else ''} ({row.arm})"
    unit = row.unit
    if math.isnan(value):
        if row.rule.startswith("joint_"):
            why = "no joint stream (e.g. JIGSAWS) or too few samples yet"
        elif row.rule in JAW_RULES:
            why = "no jaw measurement (jaw unknown, or no joint stream) or too few samples yet"
        elif row.rule == "pose_consistency":
            why = "no robot pose at this sample, or the base transform is still being fitted"
        elif row.rule == "tracking_error":
            why = "no joint setpoint at this sample"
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


class RuleTable:
    """Rows (rule, arm, item) shared by the streaming and batch results."""

    def __init__(self, robots_by_arm: Mapping[str, Robot], enabled: set[str]) -> None:
        self.rows = []
        for arm, robot in robots_by_arm.items():
            prismatic = [is_prismatic(robot, j) for j in robot.joint_names]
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

    table: RuleTable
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

    def margin(self) -> tuple[float, str, str] | None:
        """(margin, rule, arm) of the enabled rule nearest its bound: the distance to the
        nearer bound over the band's half-width (one-sided bounds: over the bound's size),
        1 at the band's middle (or at zero), 0 at the bound, < 0 violated; None when no
        enabled rule has a value and a bound (plotted in Foxglove, viz/foxglove_layout.json)."""
        v, lo, hi = self.values, self.lower, self.upper
        with np.errstate(invalid="ignore", divide="ignore"):
            fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
            both = fin_lo & fin_hi
            half = np.where(both, 0.5 * (hi - lo), np.where(fin_hi, np.abs(hi), np.abs(lo)))
            half = np.where(half > 0, half, 1.0)
            dist = np.minimum(np.where(fin_lo, v - lo, np.inf), np.where(fin_hi, hi - v, np.inf))
            m = dist / half
        ok = self.table.enabled & np.isfinite(m)
        if not ok.any():
            return None
        k = int(np.flatnonzero(ok)[np.argmin(m[ok])])
        row = self.table.rows[k]
        return float(m[k]), row.rule + (f"[{row.item}]" if row.item else ""), row.arm

    def first_violation(self) -> str | None:
        """The first violated rule's explanation (table order), None when all hold."""
        if not self.violated.any():
            return None
        viol = self.table.enabled & ((self.values < self.lower) | (self.values > self.upper))
        k = int(np.flatnonzero(viol)[0])  # the verdicts' order: only the first is built
        return self.table.explanation(k, self.values, self.lower, self.upper, self.gesture)


class EnvelopeResult:
    """The envelope over a stream: [N, R] values and violated flags; [N, R] lower/upper
    bounds are built from the gesture indices when first read (the first violations read
    only the violated samples' rows)."""

    def __init__(
        self,
        table: RuleTable,
        values: np.ndarray,
        violated: np.ndarray,
        gestures: np.ndarray,
        gidx: np.ndarray,
        lo_tab: np.ndarray,
        hi_tab: np.ndarray,
    ) -> None:
        self.table, self.values, self.violated, self.gestures = table, values, violated, gestures
        self._gidx, self._lo_tab, self._hi_tab = gidx, lo_tab, hi_tab

    @cached_property
    def lower(self) -> np.ndarray:
        return self._lo_tab[self._gidx]

    @cached_property
    def upper(self) -> np.ndarray:
        return self._hi_tab[self._gidx]

    @cached_property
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

    def _first(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(violated samples, their first violated row, values, lower, upper rows there)."""
        idx = np.flatnonzero(self.any)
        first = self.violated[idx].argmax(axis=1)
        gi = self._gidx[idx]
        return idx, first, self.values[idx], self._lo_tab[gi], self._hi_tab[gi]

    def first_violations(self) -> FirstViolations:
        """Per sample, the first violated rule's explanation or None (fusion's `violation`):
        a sequence whose explanations are built when read (fusion reads the flags, and the
        explanations only where an alarm starts)."""
        return FirstViolations(self)

    def explain_first(self, i: int) -> str:
        """The explanation of sample i's first violated rule (i violated)."""
        k = int(self.violated[i].argmax())
        gi = self._gidx[i]
        g = str(self.gestures[i]) if len(self.gestures) else ""
        return self.table.explanation(k, self.values[i], self._lo_tab[gi], self._hi_tab[gi], g)

    def first_violation_arms(self) -> list[str]:
        """Per sample, the arm of the first violated rule ("" where all hold): the arm an
        envelope alarm starting there names (as the stream's first Verdict does)."""
        out = [""] * len(self.values)
        idx, first = self._first()[:2]
        rows = self.table.rows
        for i, k in zip(idx.tolist(), first.tolist(), strict=True):
            out[i] = rows[k].arm
        return out

    def sample(self, i: int) -> EnvelopeSample:
        g = str(self.gestures[i]) if len(self.gestures) else ""
        gi = self._gidx[i]
        return EnvelopeSample(
            self.table, self.values[i], self._lo_tab[gi], self._hi_tab[gi], self.violated[i], g
        )


class FirstViolations(Sequence):
    """Per sample of an `EnvelopeResult` the first violated rule's explanation, or None where
    every rule holds; `flags` [N] says which samples are violated. Explanations are built on
    first read and kept; a list of the same strings compares equal."""

    def __init__(self, result: EnvelopeResult) -> None:
        self._result = result
        self.flags = result.any
        self._built: dict[int, str] = {}

    def __len__(self) -> int:
        return len(self.flags)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = range(len(self))[i]  # IndexError past the end; negative indices count back
        if not self.flags[i]:
            return None
        if i not in self._built:
            self._built[i] = self._result.explain_first(i)
        return self._built[i]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Sequence) and list(self) == list(other)

    __hash__ = None  # type: ignore[assignment]


def violated_flags(violation: Sequence[str | None]) -> np.ndarray:
    """[N] bool: where a per-sample violation sequence is not None (its `flags` if it has)."""
    flags = getattr(violation, "flags", None)
    if flags is not None:
        return np.asarray(flags, dtype=bool)
    return np.array([v is not None for v in violation], dtype=bool)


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


def is_prismatic(robot: Robot, joint: str) -> bool:
    m = robot.model
    return m.joints[m.getJointId(joint)].shortname().startswith("JointModelP")
