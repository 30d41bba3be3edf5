"""`write_trajectory`: one demonstration (Trajectory, kinematics, labels) into one MCAP log.

Frames, tool poses (computed at `pose_hz` from the joints unless given) and label events are
merged in time order through `LogWriter` (twin/logs/writer.py); faults carry their target and
arm from the `meta["scenario"]` record that `scenarios.faults.inject` leaves.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import robots as robot_models
from twin.fk import batch_poses
from twin.logs import blocks
from twin.logs.robot_frames import link_tree
from twin.logs.topics import COMPRESSION, LABELS, LogError, gc_paused
from twin.logs.writer import POSE_HZ, LogWriter
from twin.types import Kinematics, Trajectory, changes


def write_trajectory(
    path: str | os.PathLike[str],
    traj: Trajectory,
    kinematics: Kinematics | None = None,
    *,
    tool_poses: Mapping[str, np.ndarray] | None = None,
    compression: str = COMPRESSION,
    pose_hz: float | None = POSE_HZ,
    encoding: str = "cdr",
) -> Path:
    """Write one demonstration: joint states (if traj.arms), kinematics, tool poses, labels.

    Labels go out on change (the first frame always), faults as on/off events naming their
    target and arm (from meta["scenario"], as `inject` records them). Frames are written in
    time order, labels before the frame they apply to. Without `tool_poses`, the tool poses
    and every link on /tf (each arm's URDF on /robot/<arm>/robot_description and as an
    attachment) are computed from the joints at about `pose_hz` (None: none; inf: every
    frame). `encoding`:
    "cdr" (default) or "json" for the high-rate topics (docs/logs.md).
    """
    if not traj.arms and kinematics is None:
        raise LogError(f"{path}: nothing to write: the trajectory has no arms and no kinematics")
    labels = [n for n in LABELS if getattr(traj, n) is not None]
    info = {"rate_hz": f"{traj.rate_hz:.9g}" if len(traj) > 1 else ""}
    if traj.arms and "robot" not in traj.meta:
        info["robot"] = ",".join(f"{a}={r}" for a, r in traj.robots().items())
    kw = {"labels": labels, "info": info, "compression": compression, "encoding": encoding}
    with gc_paused(), LogWriter(path, traj.meta, **kw) as w:
        ticks = None
        if tool_poses is None and pose_hz and traj.arms:
            ticks = pose_ticks(traj.t, pose_hz)
        events = _label_events(traj)
        drawn = all(link_tree(j.robot) for j in traj.arms.values())
        if w.binary and drawn:
            write_frames(w, traj, kinematics, tool_poses, ticks, events)
        else:
            if ticks is not None and not drawn:
                tool_poses, ticks = _poses(traj, ticks), None
            _write_frames(w, traj, kinematics, tool_poses, events, ticks)
        write_robot_data(w, traj)
    return Path(path)


def pose_ticks(t: np.ndarray, pose_hz: float) -> np.ndarray:
    """The frames nearest a `pose_hz` grid (the frames that get a pose; inf: every frame)."""
    if len(t) == 0:
        return np.zeros(0, int)
    if pose_hz == np.inf:
        return np.arange(len(t))
    idx = np.unique(np.searchsorted(t, np.arange(t[0], t[-1] + 0.5 / pose_hz, 1.0 / pose_hz)))
    return idx[idx < len(t)]


WINDOW = 1024  # frames per block


def write_frames(
    w: LogWriter,
    traj: Trajectory,
    kin: Kinematics | None,
    poses: Mapping[str, np.ndarray] | None,
    ticks: np.ndarray | None,
    events: list,
) -> None:
    """Frames, kinematics, poses (computed at `ticks`, or given) and label events in blocks
    of `WINDOW` frames: each topic in time order, a block's label events before its frames."""
    main = traj.t if traj.arms else kin.t
    robots = traj.robots()
    for arm, r in robots.items():
        w.robot_description(arm, r, float(main[0]) if len(main) else 0.0)
    k = 0
    for a in range(0, max(len(main), 1), WINDOW):
        hi = main[a + WINDOW] if a + WINDOW < len(main) else np.inf
        while k < len(events) and events[k][0] < hi:
            events[k][2](w)
            k += 1
        lo = main[a] if a else -np.inf
        if traj.arms:
            sel = slice(*np.searchsorted(traj.t, [lo, hi]))
            q = {arm: j.q[sel] for arm, j in traj.arms.items()}
            jaw = {arm: j.jaw[sel] for arm, j in traj.arms.items()}
            blocks.joint_states(w, traj.t[sel], q, jaw, robots)
        if kin is not None:
            sel = slice(*np.searchsorted(kin.t, [lo, hi]))
            for arm, x in kin.arms.items():
                blocks.kinematics(w, kin.t[sel], arm, x[sel])
        if ticks is not None:
            i = ticks[(traj.t[ticks] >= lo) & (traj.t[ticks] < hi)]
            arms = {arm: (j.robot, j.q[i], j.jaw[i]) for arm, j in traj.arms.items()}
            blocks.robot_poses(w, traj.t[i], arms)
        if poses:  # sample by sample, every arm at each (one /tf topic in time order)
            ok = {arm: np.isfinite(T[:, 3, 3]) for arm, T in poses.items()}
            for i in np.flatnonzero((traj.t >= lo) & (traj.t < hi)).tolist():
                for arm, T in poses.items():
                    if ok[arm][i]:
                        w.tool_pose(float(traj.t[i]), arm, T[i])
    for _, _, call in events[k:]:
        call(w)


def write_robot_data(w: LogWriter, traj: Trajectory) -> None:
    """The robot's own poses (/robot/<arm>/measured_pose) and joint setpoints
    (/robot/setpoint_joint_states) of arms that carry them, at the frames that have them."""
    robots = traj.robots()
    tl = traj.t.tolist()
    for arm, a in traj.arms.items():
        if a.measured_pose is not None:
            ok = np.isfinite(a.measured_pose).all(axis=(1, 2))
            for i in np.flatnonzero(ok).tolist():
                w.measured_pose(tl[i], arm, a.measured_pose[i])
    sp = {a: j.setpoint_q for a, j in traj.arms.items() if j.setpoint_q is not None}
    if sp:
        ok = np.logical_and.reduce([np.isfinite(x).all(axis=1) for x in sp.values()])
        for i in np.flatnonzero(ok).tolist():
            w.setpoint_joint_states(tl[i], {a: x[i] for a, x in sp.items()}, robots)


def _label_events(traj: Trajectory) -> list[tuple[float, int, Any]]:
    """(time, order, write-call) for every label change, in time order."""
    ev: list[tuple[float, int, Any]] = []
    t = traj.t.tolist()
    if traj.gesture is not None:
        g = [str(x) for x in traj.gesture]
        for i in changes(g):
            ev.append((t[i], len(ev), lambda w, i=i: w.gesture(t[i], g[i])))
    if traj.erroneous is not None or traj.error_onset is not None:
        on = (
            traj.error_onset.astype(float).tolist()
            if traj.error_onset is not None
            else [math.nan] * len(t)
        )
        er = (
            [bool(x) for x in traj.erroneous]
            if traj.erroneous is not None
            else [not math.isnan(x) for x in on]
        )
        keys = [(e, None if math.isnan(o) else o) for e, o in zip(er, on, strict=True)]
        for i in changes(keys):
            ev.append((t[i], len(ev), lambda w, i=i: w.error(t[i], keys[i][0], keys[i][1])))
    if traj.fault is not None:
        f = [str(x) for x in traj.fault]
        what = _fault_records(traj.meta)
        for i in changes(f):
            prev = f[i - 1] if i else ""
            if prev:
                ev.append((t[i], len(ev), lambda w, i=i, p=prev: w.fault(t[i], p, **what(p))))
            if f[i]:
                ev.append((t[i], len(ev), lambda w, i=i: w.fault(t[i], f[i], **what(f[i], True))))
    ev.sort(key=lambda e: (e[0], e[1]))
    return ev


def _fault_records(meta: Mapping[str, Any]) -> Any:
    """label -> LogWriter.fault keywords (target, value, active, arm) of the fault(s) it
    names ('f1+f2': joined with '+'), from the meta["scenario"]["faults"] records of
    `scenarios.faults.inject`."""
    scn = meta.get("scenario")
    recs = scn.get("faults") if isinstance(scn, Mapping) else None
    by_id = {r.get("id"): r for r in recs or [] if isinstance(r, Mapping)}

    def what(label: str, active: bool = False) -> dict[str, Any]:
        found = [by_id[i] for i in label.split("+") if i in by_id]
        target = "+".join(str(r.get("target", "")) for r in found)
        arms = [r.get("arm", "") for r in found]
        arm = "+".join(",".join(a) if isinstance(a, list) else str(a) for a in arms)
        value = [r.get("value", r.get("amount")) for r in found] if len(found) > 1 else None
        if len(found) == 1:
            value = found[0].get("value", found[0].get("amount"))
        return {"target": target, "value": value, "active": active, "arm": arm}

    return what


def _poses(traj: Trajectory, idx: np.ndarray) -> dict[str, np.ndarray]:
    """Tool poses of every arm on the frames `idx` (NaN rows elsewhere: skipped by
    `_write_frames`)."""
    t = traj.t
    if len(t) == 0:
        return {}
    out = {}
    for arm, j in traj.arms.items():
        T = np.full((len(t), 4, 4), np.nan)
        T[idx] = batch_poses(robot_models.load(j.robot), j.q[idx])  # the tool frame
        out[arm] = T
    return out


def _write_frames(
    w: LogWriter,
    traj: Trajectory,
    kin: Kinematics | None,
    poses: Mapping[str, np.ndarray] | None,
    events: list,
    ticks: np.ndarray | None = None,
) -> None:
    """Merge joint frames, kinematics frames, poses (given, or drawn from the joints at
    `ticks`) and label events in time order, one message at a time."""
    streams: list[tuple[float, int, Any]] = []
    if traj.arms:
        robots = traj.robots()
        ql = {a: j.q.tolist() for a, j in traj.arms.items()}
        jl = {a: j.jaw.tolist() for a, j in traj.arms.items()}
        for i, ti in enumerate(traj.t.tolist()):
            streams.append((ti, 1, (i, ql, jl, robots)))
    if kin is not None:
        kl = {a: k.tolist() for a, k in kin.arms.items()}
        for i, ti in enumerate(kin.t.tolist()):
            streams.append((ti, 2, (i, kl)))
    for arm, T in (poses or {}).items():
        keep = np.isfinite(T[:, 3, 3]).tolist()  # computed poses: NaN rows between samples
        for i, ti in enumerate(traj.t.tolist()):
            if keep[i]:
                streams.append((ti, 3, (arm, T[i])))
    for i in [] if ticks is None else ticks.tolist():
        for arm, j in traj.arms.items():
            streams.append((float(traj.t[i]), 3, (arm, j.robot, j.q[i], float(j.jaw[i]))))
    streams.sort(key=lambda s: (s[0], s[1]))  # stable: frames keep their order within a kind
    k = 0
    for ti, kind, payload in streams:
        while k < len(events) and events[k][0] <= ti:
            events[k][2](w)
            k += 1
        if kind == 1:
            i, ql, jl, robots = payload
            w.joint_states(
                ti, {a: q[i] for a, q in ql.items()}, {a: j[i] for a, j in jl.items()}, robots
            )
        elif kind == 2:
            i, kl = payload
            for arm, rows in kl.items():
                w.kinematics(ti, arm, rows[i])
        elif len(payload) == 4:
            w.robot_pose(ti, *payload)
        else:
            w.tool_pose(ti, *payload)
    for _, _, call in events[k:]:
        call(w)
