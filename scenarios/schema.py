"""Fault-scenario files: the format, its validation and the parsed, typed `Scenario`.

A scenario is a YAML mapping `{id, description, faults: [...]}`; the format is written down in
docs/scenarios.md. Validation is hand-written rather than a JSON Schema because the messages
matter more than the machinery: every error names the file, the key path (for example
`faults[1].window.start`) and what was expected, and the CLI turns it into exit code 2.
Values may be a number or a `[low, high]` range; ranges are drawn per run by the injector.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robots.errors import InputError

SIGNAL_TARGETS = ("grasper_angle", "cartesian", "joint")
PACKET_TARGETS = ("drop", "delay", "freeze", "noise")
ARMS = ("left", "right", "transfer", "other", "both")
VALUE_KINDS = ("ramp", "offset", "jump")
GESTURE_RE = re.compile(r"^G([1-9]|1[0-5])$")

Number = float | tuple[float, float]


class ScenarioError(InputError):
    """A scenario that cannot be used; the message names the file, key path and expectation."""


@dataclass(frozen=True)
class Window:
    """When a fault is active. kind "fraction" (start/end in 0..1 of the trajectory), "time"
    (start/end in s from the first sample) or "gesture" (onset of `gesture` + offset, for
    `duration` s, or to the end of that gesture when duration is None)."""

    kind: str
    start: float = 0.0
    end: float = 0.0
    gesture: str = ""
    offset: float = 0.0
    duration: float | None = None


@dataclass(frozen=True)
class Value:
    """How a signal fault changes its signal: "ramp" towards `amount` by `theta` per sample
    (at 1 kHz), a constant "offset", or a sudden "jump" to `amount` held over the window."""

    kind: str
    amount: Number
    theta: float | None = None


@dataclass(frozen=True)
class Fault:
    """One fault. `path` is its key path in the file (for errors found when it is applied)."""

    id: str
    target: str  # one of SIGNAL_TARGETS or PACKET_TARGETS
    arm: str
    window: Window
    value: Value | None = None
    joint: str = ""  # for target "joint"
    direction: tuple[float, float, float] | None = None  # cartesian; None = equal split
    frame: str = "base"  # cartesian offsets: the arm's "base" frame or "world"
    probability: float = 1.0  # drop
    delay: float = 0.0  # delay, s
    sigma: Number | tuple[float, ...] = 0.0  # noise on the arm joints (rad or m)
    sigma_jaw: float = 0.0  # noise on the jaw (rad)
    path: str = ""


@dataclass(frozen=True)
class Scenario:
    id: str
    description: str
    faults: tuple[Fault, ...]
    source: str = "<scenario>"
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False)


# ---------------------------------------------------------------- small checkers


class _Checker:
    """Builds error messages of one shape: "<file>: <key path>: expected ..., got ..."."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, expected: str, got: Any = None, show_got: bool = True) -> None:
        where = path or "(top level)"
        tail = f", got {got!r}" if show_got else ""
        raise ScenarioError(f"{self.source}: {where}: expected {expected}{tail}")

    def mapping(self, v: Any, path: str, required: tuple[str, ...], optional: tuple[str, ...]):
        if not isinstance(v, Mapping):
            self.fail(path, "a mapping", v)
        for key in required:
            if key not in v:
                self.fail(_join(path, key), "this key (it is missing)", show_got=False)
        for key in v:
            if key not in required and key not in optional:
                allowed = ", ".join(required + optional)
                self.fail(_join(path, str(key)), f"one of the keys {allowed}", key, show_got=False)
        return v

    def number(self, v: Any, path: str, lo: float = -math.inf, hi: float = math.inf) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            self.fail(path, "a finite number", v)
        if not lo <= v <= hi:
            self.fail(path, f"a number in [{lo}, {hi}]", v)
        return float(v)

    def positive(self, v: Any, path: str) -> float:
        x = self.number(v, path)
        if x <= 0:
            self.fail(path, "a positive number", v)
        return x

    def amount(self, v: Any, path: str, lo: float = -math.inf) -> Number:
        """A number or a [low, high] range with low <= high."""
        if isinstance(v, list | tuple):
            if len(v) != 2:
                self.fail(path, "a number or a [low, high] range", v)
            a = self.number(v[0], f"{path}[0]", lo)
            b = self.number(v[1], f"{path}[1]", lo)
            if a > b:
                self.fail(path, "a range [low, high] with low <= high", v)
            return (a, b)
        return self.number(v, path, lo)

    def string(self, v: Any, path: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(v, str) or not v:
            self.fail(path, "a non-empty string", v)
        if choices is not None and v not in choices:
            self.fail(path, "one of " + ", ".join(choices), v)
        return v


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


# ---------------------------------------------------------------- parsing


def _window(c: _Checker, v: Any, path: str) -> Window:
    if not isinstance(v, Mapping):
        c.fail(path, "a mapping {start, end} (fractions), {start_s, end_s} or {at: G<n>, ...}", v)
    if "at" in v:
        c.mapping(v, path, ("at",), ("offset_ms", "duration_ms"))
        g = c.string(v["at"], _join(path, "at"))
        if not GESTURE_RE.match(g):
            c.fail(_join(path, "at"), "a gesture name G1..G15", g)
        offset = c.number(v.get("offset_ms", 0.0), _join(path, "offset_ms")) / 1000.0
        dur = v.get("duration_ms")
        duration = None if dur is None else c.positive(dur, _join(path, "duration_ms")) / 1000.0
        return Window("gesture", gesture=g, offset=offset, duration=duration)
    if "start_s" in v or "end_s" in v:
        c.mapping(v, path, ("start_s", "end_s"), ())
        a = c.number(v["start_s"], _join(path, "start_s"), 0.0)
        b = c.number(v["end_s"], _join(path, "end_s"), 0.0)
        if b <= a:
            c.fail(_join(path, "end_s"), f"a time after start_s ({a})", b)
        return Window("time", a, b)
    c.mapping(v, path, ("start", "end"), ())
    a = c.number(v["start"], _join(path, "start"), 0.0, 1.0)
    b = c.number(v["end"], _join(path, "end"), 0.0, 1.0)
    if b <= a:
        c.fail(_join(path, "end"), f"a fraction after start ({a})", b)
    return Window("fraction", a, b)


def _value(c: _Checker, v: Any, path: str, target: str) -> Value:
    kinds = ("ramp", "offset") if target == "cartesian" else VALUE_KINDS
    if not isinstance(v, Mapping):
        c.fail(path, "a mapping with one of " + ", ".join(kinds), v)
    given = [k for k in kinds if k in v]
    if len(given) != 1:
        c.fail(path, "exactly one of " + ", ".join(kinds), dict(v), show_got=True)
    kind = given[0]
    c.mapping(v, path, (kind,), ("theta",) if kind == "ramp" else ())
    lo = 0.0 if target == "cartesian" else -math.inf
    amount = c.amount(v[kind], _join(path, kind), lo)
    theta = None
    if kind == "ramp":
        if "theta" not in v:
            c.fail(_join(path, "theta"), "the ramp step per sample (it is missing)", show_got=False)
        theta = c.positive(v["theta"], _join(path, "theta"))
    return Value(kind, amount, theta)


def _direction(c: _Checker, v: Any, path: str) -> tuple[float, float, float]:
    if not isinstance(v, list | tuple) or len(v) != 3:
        c.fail(path, "a 3-vector [x, y, z]", v)
    d = [c.number(x, f"{path}[{i}]") for i, x in enumerate(v)]
    norm = math.sqrt(sum(x * x for x in d))
    if norm == 0:
        c.fail(path, "a non-zero direction", v)
    return (d[0] / norm, d[1] / norm, d[2] / norm)


def _target(c: _Checker, v: Any, path: str) -> tuple[str, str]:
    expected = "grasper_angle, cartesian, joint:<name>, drop, delay, freeze or noise"
    if not isinstance(v, str):
        c.fail(path, expected, v)
    if v.startswith("joint:"):
        name = v[len("joint:") :]
        if not name:
            c.fail(path, "joint:<name> with a joint name", v)
        return "joint", name
    if v not in SIGNAL_TARGETS + PACKET_TARGETS or v == "joint":
        c.fail(path, expected, v)
    return v, ""


_COMMON = ("id", "target", "arm", "window")


def _fault(c: _Checker, v: Any, path: str, index: int) -> Fault:
    if not isinstance(v, Mapping):
        c.fail(path, "a fault mapping {target, arm, window, ...}", v)
    if "target" not in v:
        c.fail(_join(path, "target"), "this key (it is missing)", show_got=False)
    target, joint = _target(c, v["target"], _join(path, "target"))
    extra = {
        "grasper_angle": ("value",),
        "joint": ("value",),
        "cartesian": ("value", "direction", "frame"),
        "drop": ("probability",),
        "delay": ("delay_ms",),
        "freeze": (),
        "noise": ("sigma", "sigma_jaw"),
    }[target]
    required = {"drop": (), "delay": ("delay_ms",), "freeze": (), "noise": ("sigma",)}.get(
        target, ("value",)
    )
    is_packet = target in PACKET_TARGETS
    req = ("target", "window") + (() if is_packet else ("arm",)) + required
    opt = tuple(k for k in _COMMON + extra if k not in req)
    c.mapping(v, path, req, opt)
    arm = c.string(v.get("arm", "both"), _join(path, "arm"), ARMS)
    if arm == "both" and not is_packet:
        c.fail(_join(path, "arm"), "left, right, transfer or other for a signal fault", arm)
    fid = c.string(v["id"], _join(path, "id")) if "id" in v else f"f{index}:{v['target']}"
    kw: dict[str, Any] = {}
    if "value" in v:
        kw["value"] = _value(c, v["value"], _join(path, "value"), target)
    if "direction" in v:
        kw["direction"] = _direction(c, v["direction"], _join(path, "direction"))
    if "frame" in v:
        kw["frame"] = c.string(v["frame"], _join(path, "frame"), ("base", "world"))
    if "probability" in v:
        p = c.number(v["probability"], _join(path, "probability"), 0.0, 1.0)
        kw["probability"] = p
    if "delay_ms" in v:
        kw["delay"] = c.positive(v["delay_ms"], _join(path, "delay_ms")) / 1000.0
    if "sigma" in v:
        s = v["sigma"]
        if isinstance(s, list) and len(s) != 2:  # per joint; a pair is a [low, high] range
            if len(s) != 6:
                c.fail(
                    _join(path, "sigma"), "a number, a [low, high] range or 6 per-joint values", s
                )
            kw["sigma"] = tuple(c.number(x, f"{path}.sigma[{i}]", 0.0) for i, x in enumerate(s))
        else:
            kw["sigma"] = c.amount(s, _join(path, "sigma"), 0.0)
    if "sigma_jaw" in v:
        kw["sigma_jaw"] = c.number(v["sigma_jaw"], _join(path, "sigma_jaw"), 0.0)
    window = _window(c, v["window"], _join(path, "window"))
    return Fault(fid, target, arm, window, joint=joint, path=path, **kw)


def parse_fault(data: Any, source: str, path: str, index: int = 0) -> Fault:
    """Validate one fault mapping found at key path `path` of file `source`."""
    return _fault(_Checker(source), data, path, index)


def parse_scenario(data: Any, source: str = "<scenario>", prefix: str = "") -> Scenario:
    """Validate a scenario given as plain data (a parsed YAML mapping) and return it typed.

    `prefix` is prepended to key paths (a campaign names where an inline scenario sits)."""
    c = _Checker(source)
    c.mapping(data, prefix, ("id", "faults"), ("description",))
    sid = c.string(data["id"], _join(prefix, "id"))
    desc = data.get("description", "")
    if not isinstance(desc, str):
        c.fail(_join(prefix, "description"), "a string", desc)
    faults = data["faults"]
    if not isinstance(faults, list) or not faults:
        c.fail(_join(prefix, "faults"), "a non-empty list of faults", faults)
    parsed = tuple(_fault(c, f, f"{_join(prefix, 'faults')}[{i}]", i) for i, f in enumerate(faults))
    ids = [f.id for f in parsed]
    for i, fid in enumerate(ids):
        if fid in ids[:i]:
            c.fail(f"{_join(prefix, 'faults')}[{i}].id", "an id not used by another fault", fid)
    return Scenario(sid, desc, parsed, source, data)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file (safe loader); a missing or malformed file is a ScenarioError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:  # a binary or damaged file (found by benchmarks/fuzz.py)
        raise ScenarioError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ScenarioError(f"{p}: not valid YAML{where}: {getattr(exc, 'problem', exc)}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate one scenario file."""
    return parse_scenario(read_yaml(path), str(path))
