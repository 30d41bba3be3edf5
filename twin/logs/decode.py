"""Per-topic decoding of a log's JSON payloads into checked arrays (used by the reader).

Every check names the file, the topic and the 0-based message index: malformed JSON, missing
fields, wrong types, non-finite numbers (orjson writes NaN/inf as null), time going backwards.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import orjson

import robots as robot_models
from twin.logs.topics import FAULTS, JOINT_STATES, LogError
from twin.logs.topics import where as _where
from twin.types import N_KIN, ArmJoints


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """[N, 4] quaternions (x, y, z, w) -> [N, 3, 3] rotation matrices."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )


def decode(path: Path, topic: str, datas: list[bytes]) -> list[dict[str, Any]]:
    """Parse every JSON payload; the first that fails (or is no object) is named."""
    msgs = []
    i = 0
    try:
        for d in datas:
            msgs.append(orjson.loads(d))
            i += 1
    except orjson.JSONDecodeError as exc:
        raise LogError(f"{_where(path, topic, i)}: not valid JSON ({exc})") from exc
    for i, m in enumerate(msgs):
        if type(m) is not dict:
            raise LogError(f"{_where(path, topic, i)}: not a JSON object")
    return msgs


# ---------------------------------------------------------------- per-topic decoding


def floats(path: Path, topic: str, what: str, values: list[Any]) -> np.ndarray:
    """Values (scalars or equal-length rows) -> float64 array; refuse non-numbers, NaN, inf."""
    try:
        a = np.array(values, dtype=float)
        ok = not any(isinstance(v, bool | str) for v in values[:1])
    except (TypeError, ValueError):
        a, ok = None, False
    if a is None or not ok:
        for i, v in enumerate(values):
            row = v if isinstance(v, list) else [v]
            if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in row):
                raise LogError(f"{_where(path, topic, i)}: {what} must be numbers, got {v!r}")
        raise LogError(f"{path}: {topic}: {what} rows differ in length")
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise LogError(
            f"{_where(path, topic, i)}: non-finite value in {what} "
            f"({values[i]!r}; NaN/inf are written as null)"
        )
    return a


def rows(path: Path, topic: str, what: str, rows: list[Any], width: int) -> np.ndarray:
    for i, r in enumerate(rows):
        if type(r) is not list or len(r) != width:
            n = len(r) if isinstance(r, list) else type(r).__name__
            raise LogError(f"{_where(path, topic, i)}: {what} has {n} values, expected {width}")
    return floats(path, topic, what, rows) if rows else np.zeros((0, width))


def times(path: Path, topic: str, msgs: list[dict], strict: bool, epoch_ns: int = 0) -> np.ndarray:
    """The `t` of every message (foxglove: timestamp - epoch), checked finite and not going
    back."""
    vals: list[Any] = []
    i = 0
    try:
        if msgs and "t" not in msgs[0] and "timestamp" in msgs[0]:
            for i in range(len(msgs)):
                ts = msgs[i]["timestamp"]
                vals.append((ts["sec"] * 1_000_000_000 + ts["nsec"] - epoch_ns) * 1e-9)
        else:
            for i in range(len(msgs)):
                vals.append(msgs[i]["t"])
    except (KeyError, TypeError) as exc:
        raise LogError(
            f"{_where(path, topic, i)}: message has no time (missing or bad {exc})"
        ) from exc
    t = floats(path, topic, "t", vals) if vals else np.zeros(0)
    d = np.diff(t)
    bad = d < 0 if not strict else d <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        what = "time goes backwards" if d[i - 1] < 0 else "time repeats"
        raise LogError(f"{_where(path, topic, i)}: {what} (t={t[i]!r} after {t[i - 1]!r})")
    return t


def field(
    path: Path,
    topic: str,
    msgs: list[dict],
    key: str,
    types: tuple[type, ...],
    optional: bool = False,
) -> list[Any]:
    out = []
    for i, m in enumerate(msgs):
        if key not in m:
            raise LogError(f"{_where(path, topic, i)}: missing field {key!r}")
        v = m[key]
        if v is None and float in types and not optional:
            raise LogError(
                f"{_where(path, topic, i)}: non-finite value in {key!r} "
                "(null; NaN/inf are written as null)"
            )
        if not (isinstance(v, types) or (optional and v is None)) or (
            bool not in types and isinstance(v, bool)
        ):
            raise LogError(f"{_where(path, topic, i)}: field {key!r} has wrong type ({v!r})")
        out.append(v)
    return out


def joint_states(
    path: Path, msgs: list[dict], topic: str = JOINT_STATES
) -> tuple[np.ndarray, dict[str, ArmJoints]]:
    t = times(path, topic, msgs, strict=True)
    first = msgs[0].get("arms") if msgs else None
    if not isinstance(first, dict) or not first:
        raise LogError(f"{_where(path, topic, 0)}: field 'arms' must be a non-empty object")
    names = list(first)
    spec: dict[str, tuple[str, int]] = {}
    for arm in names:
        robot = first[arm].get("robot") if isinstance(first[arm], dict) else None
        try:
            spec[arm] = (robot, robot_models.load(str(robot)).nq)
        except Exception as exc:  # RobotError, or a model that fails to load
            raise LogError(
                f"{_where(path, topic, 0)}: arm {arm!r}: unknown robot {robot!r} ({exc})"
            ) from exc
    i, arm = 0, names[0]
    flat: dict[str, list] = {a: [] for a in names}  # per arm all positions, then all jaws
    jaws: dict[str, list] = {a: [] for a in names}
    try:
        for i, m in enumerate(msgs):
            arms = m["arms"]
            if len(arms) != len(names) or list(arms) != names:
                raise LogError(
                    f"{_where(path, topic, i)}: arms {list(arms)} differ from the "
                    f"first message's {names}"
                )
            for arm, (robot, nq) in spec.items():
                a = arms[arm]
                pos = a["position"]
                if a["robot"] != robot:
                    raise LogError(
                        f"{_where(path, topic, i)}: arm {arm!r} robot "
                        f"{a['robot']!r} differs from the first message's {robot!r}"
                    )
                if type(pos) is not list or len(pos) != nq:
                    n = len(pos) if isinstance(pos, list) else "no"
                    raise LogError(
                        f"{_where(path, topic, i)}: arm {arm!r}: {n} joint values, "
                        f"robot {robot} has {nq}"
                    )
                flat[arm] += pos
                jaws[arm].append(a["jaw"])
    except (KeyError, TypeError) as exc:
        raise LogError(
            f"{_where(path, topic, i)}: arm {arm!r}: malformed joint state (missing or bad {exc})"
        ) from exc
    arms_out = {}
    for arm, (robot, nq) in spec.items():
        q = _rows_of(path, topic, f"{arm} position", flat[arm], nq, msgs, arm)
        jaw = floats(path, topic, f"{arm} jaw", jaws[arm])
        arms_out[arm] = ArmJoints(robot, q, jaw)
    return t, arms_out


def _rows_of(
    path: Path, topic: str, what: str, flat: list, width: int, msgs: list[dict], arm: str
) -> np.ndarray:
    """The joint rows from their values in one flat list (one array call instead of one per
    row, the same conversion); a value that does not convert or is not finite goes the
    row-by-row way of `floats`, which names the message."""
    try:
        a = np.array(flat, dtype=float).reshape(-1, width)
    except (TypeError, ValueError):
        a = None
    if a is not None and np.isfinite(a).all():
        return a
    return floats(path, topic, what, [m["arms"][arm]["position"] for m in msgs])


_KIN_FIELDS = (("position", 3), ("rotation", 9), ("velocity", 3), ("angular_velocity", 3))


def kinematics(path: Path, topic: str, msgs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    t = times(path, topic, msgs, strict=True)
    out = np.empty((len(msgs), N_KIN))
    col = 0
    for key, width in _KIN_FIELDS:
        out[:, col : col + width] = rows(
            path, topic, key, field(path, topic, msgs, key, (list,)), width
        )
        col += width
    out[:, col] = floats(path, topic, "grasper", field(path, topic, msgs, "grasper", (int, float)))
    return t, out


def tool_poses(
    path: Path, topic: str, msgs: list[dict], epoch_ns: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    t = times(path, topic, msgs, strict=True, epoch_ns=epoch_ns)
    p, q = [], []
    i = 0
    try:
        for i in range(len(msgs)):
            pose = msgs[i]["pose"]
            p.append([pose["position"][k] for k in "xyz"])
            q.append([pose["orientation"][k] for k in "xyzw"])
    except (KeyError, TypeError) as exc:
        raise LogError(f"{_where(path, topic, i)}: malformed pose (missing or bad {exc})") from exc
    T = np.zeros((len(msgs), 4, 4))
    T[:, 3, 3] = 1.0
    T[:, :3, 3] = floats(path, topic, "position", p).reshape(-1, 3)
    if len(msgs):
        T[:, :3, :3] = quat_matrix(floats(path, topic, "orientation", q))
    return t, T


def project(
    frames: np.ndarray, times: np.ndarray, values: list[Any], default: Any, dtype: Any
) -> np.ndarray:
    """Per frame the value of the last message at or before it (default before the first)."""
    table = np.array(list(values) + [default], dtype=dtype)
    idx = np.searchsorted(times, frames, side="right") - 1
    idx[idx < 0] = len(values)
    return table[idx]


def fault_states(msgs: list[dict], path: Path) -> list[str]:
    """After each /faults message: the most recently activated fault still active, or ''."""
    ids = field(path, FAULTS, msgs, "scenario_id", (str,))
    act = field(path, FAULTS, msgs, "active", (bool,))
    active: list[str] = []
    out = []
    for sid, on in zip(ids, act, strict=True):
        if sid in active:
            active.remove(sid)
        if on:
            active.append(sid)
        out.append(active[-1] if active else "")
    return out
