"""Blocks of CDR messages written at once: `write_trajectory`'s path for whole recordings.

The same messages (and bytes) as `LogWriter.joint_states` / `kinematics` / `robot_pose` one
by one, with the same checks, built with a few numpy calls per block (`cdr.Layout.encode`,
`McapFile.rows`): a block's payloads never become Python objects.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from twin.logs import cdr
from twin.logs.poses import _IDENTITY, _xyz
from twin.logs.robot_frames import quats
from twin.logs.topics import JOINT_STATES, TF, LogError, kinematics_topic, tool_pose_topic
from twin.logs.topics import where as _where
from twin.logs.writer import LogWriter


def _rows(w: LogWriter, topic: str, schema: str, t: np.ndarray, rows: np.ndarray, strict: bool):
    """Append rows (one payload each) at times t, with `_emit`'s time checks."""
    if not len(t):
        return
    step = np.diff(t, prepend=w._last_t.get(topic, -1.0))
    bad = ~((t >= 0.0) & np.isfinite(t) & ((step > 0) if strict else (step >= 0)))
    if bad.any():
        i = int(np.argmax(bad))
        raise LogError(
            f"{_where(w.path, topic, w._count.get(topic, 0) + i)}: time {t[i]!r} is not after "
            f"{(t[i - 1] if i else w._last_t.get(topic, -1.0))!r} (or not finite, or < 0)"
        )
    if w._closed:
        raise LogError(f"{w.path}: {topic}: write after close")
    cid = w._channel(topic, schema)
    i = w._count[topic]
    ns = np.rint(t * 1e9).astype(np.int64) + w.epoch_ns  # = round(t * 1e9), as _emit
    w._w.rows(cid, ns, rows, i)
    w._last_t[topic] = float(t[-1])
    w._count[topic] = i + len(t)


def _finite(w: LogWriter, topic: str, what: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    if bad.any():
        i = w._count.get(topic, 0) + int(np.argmax(bad))
        raise LogError(f"{_where(w.path, topic, i)}: non-finite value in {what}")


def joint_states(
    w: LogWriter,
    t: np.ndarray,
    q_by_arm: Mapping[str, np.ndarray],
    jaw_by_arm: Mapping[str, np.ndarray],
    robots: Mapping[str, str],
) -> None:
    """/robot/joint_states for the samples t (q [N, nq] and jaw [N] per arm)."""
    key, cols = [], {"t": t}
    for i, (arm, q) in enumerate(q_by_arm.items()):
        w._joint_count(JOINT_STATES, arm, robots[arm], q.shape[1])
        key.append((arm, robots[arm], q.shape[1]))
        _finite(w, JOINT_STATES, f"{arm} position", q)
        _finite(w, JOINT_STATES, f"{arm} jaw", jaw_by_arm[arm])
        cols[f"{i}.q"], cols[f"{i}.jaw"] = q, jaw_by_arm[arm]
    lay = w._layout(JOINT_STATES, tuple(key), cdr.joint_states, True)
    rows = lay.encode(cols, len(t))
    _rows(w, JOINT_STATES, "twin_msgs/msg/JointStates", t, rows, True)


def kinematics(w: LogWriter, t: np.ndarray, arm: str, k: np.ndarray) -> None:
    """/robot/<arm>/kinematics for the samples t (k [N, 19])."""
    topic = kinematics_topic(arm)
    _finite(w, topic, "kinematics", k)
    cols = {"t": t, "position": k[:, 0:3], "rotation": k[:, 3:12], "velocity": k[:, 12:15]}
    cols |= {"angular_velocity": k[:, 15:18], "grasper": k[:, 18]}
    _rows(w, topic, "twin_msgs/msg/Kinematics", t, cdr.KINEMATICS.encode(cols, len(t)), True)


def robot_poses(
    w: LogWriter, t: np.ndarray, arms: Mapping[str, tuple[str, np.ndarray, np.ndarray]]
):
    """Per pose time t: each arm's tool pose and one /tf message with every arm's links
    (`LogWriter.robot_pose` for all arms at once); arms = {arm: (robot, q [N, nq], jaw [N])}."""
    n = len(t)
    if not n:
        return
    ns = np.rint(t * 1e9).astype(np.int64) + w.epoch_ns
    sec, nsec = ns // 1_000_000_000, ns % 1_000_000_000
    pairs, ps, qs = [], [], []
    for arm, (robot, q, jaw) in arms.items():
        fk = w._link_fk(arm, robot)
        if fk is None:
            raise LogError(f"{w.path}: robot {robot!r} has no URDF to draw its links from")
        rel, tool = fk.transforms(q, jaw)
        base = w._bases.get(arm, _IDENTITY)
        Ts = np.concatenate([rel, tool[:, None]], axis=1)  # [N, J + 1, 4, 4]
        _finite(w, tool_pose_topic(arm), "pose", Ts)
        p = np.empty((n, Ts.shape[1] + 2, 3))
        r = np.empty((n, Ts.shape[1] + 2, 4))
        p[:, 0], r[:, 0] = _xyz(base["position"]), _xyz(base["orientation"], "xyzw")
        p[:, 1], r[:, 1] = 0.0, (0.0, 0.0, 0.0, 1.0)
        p[:, 2:], r[:, 2:] = Ts[..., :3, 3], quats(Ts[..., :3, :3])
        pairs += fk.tree.pairs(arm)
        ps.append(p)
        qs.append(r)
        lay = w._layout(tool_pose_topic(arm), (f"{arm}_base",), _pose_layout, True)
        cols = {"sec": sec, "nsec": nsec, "p": p[:, -1], "q": r[:, -1]}
        _rows(
            w, tool_pose_topic(arm), "foxglove_msgs/msg/PoseInFrame", t, lay.encode(cols, n), True
        )
    P, Q = np.concatenate(ps, axis=1), np.concatenate(qs, axis=1)
    lay = w._layout(TF, tuple(pairs), cdr.frame_transforms, False)
    cols = {}
    for i in range(len(pairs)):
        cols |= {f"{i}.sec": sec, f"{i}.nsec": nsec, f"{i}.p": P[:, i], f"{i}.q": Q[:, i]}
    _rows(w, TF, "foxglove_msgs/msg/FrameTransforms", t, lay.encode(cols, n), False)


def _pose_layout(key: tuple) -> cdr.Layout:
    return cdr.pose_in_frame(key[0])
