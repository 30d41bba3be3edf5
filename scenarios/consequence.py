"""Ground truth without video: a block-in-grasp model decides what a (faulty) Block Transfer did.

The model follows the transfer arm's tool tip (world frame, from the joints and meta["bases"])
and its jaw opening:

1. grasp: the block is picked up at the first sample, before the release gesture G11, where
   the jaw is closed (opening < `close_threshold`) with the tip within `reach` of the block;
   never -> "grasp failure" (in G2);
2. carrying: the block moves with the tip and falls out as soon as the opening exceeds the
   demonstration's drop threshold -> "block-drop" in the gesture where that happens;
3. release (G11): the block leaves the grasper at the first G11 sample where the opening
   exceeds the release threshold. If that does not happen within `release_phase_s` of the G11
   onset (the release part of G11; a normal release is done in about 1 s) -> "dropoff
   failure", even if the block falls out later elsewhere (e.g. when a fault ends); its time is
   the planned start of the release (meta["release_time"][0], else the G11 onset). A release
   with the tip farther than the receptacle radius (+ `place_margin`) from the receptacle axis
   (horizontal distance; world z is up) -> "wrong-place drop" at the release time;
4. collisions, where the work cell's geometry says a drift ends: the tool tip more than
   `table_margin` below the table top (z = 0), or, while the block is carried (from lift-off,
   the tip `lift_height` above where it grasped, until it leaves the grasper), the block's
   bottom (tip z - block size / 2) that far below it -> "table collision"; the two tool tips
   closer than `arm_clearance` -> "arm collision". Whichever comes first of a collision and
   the block leaving the grasper is the error (a drift into the table during the carry is a
   collision, not a drop).

Thresholds vary per demonstration (a grip differs from grasp to grasp): the drop threshold is
uniform in drop_threshold ± drop_spread, the release threshold is the drop threshold +
release_margin (the jaws must clear the block, a little more than the opening that lets it
slip); the draw comes from a generator seeded by meta seed/subject/trial, so the same
demonstration always gets the same thresholds, faulty or not. docs/campaign.md explains how
the defaults were calibrated against the published table. As in the method, the gesture in
which the error manifests is erroneous for its whole span; `error_onset` holds the error's
time on those frames.

Beside the method's label, `label` records the causal truth a causal monitor can meet
(docs/alarms.md): `fault_active` per frame (an injected fault is active: `fault` != "") and
`unsafe`, from the onset of the fault that leads to the error until the error's gesture ends.
The rule that finds that fault (by time, not by counterfactual) is in twin/labels.py; `unsafe`
never starts before a fault (or, with no fault before it, the error).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scenarios.block_transfer import world_tool_positions
from twin.labels import fault_active_from, unsafe_labels
from twin.types import Trajectory

ERROR_TYPES = (
    "block-drop",
    "dropoff failure",
    "wrong-place drop",
    "grasp failure",
    "table collision",
    "arm collision",
)


@dataclass(frozen=True)
class ConsequenceParams:
    """Defaults of the block-in-grasp model (rad, m)."""

    drop_threshold: float = 0.94
    drop_spread: float = 0.06
    release_margin: float = 0.03
    close_threshold: float = 0.5
    reach: float = 0.012
    place_margin: float = 0.0
    release_phase_s: float = 2.0
    table_margin: float = 0.002  # how far into the table (tissue compliance) is a collision
    lift_height: float = 0.01  # the carry begins this far above the grasp height
    arm_clearance: float = 0.005  # tool tips closer than this touch (jaws ~5 mm wide)


@dataclass(frozen=True)
class Event:
    type: str
    gesture: str
    time: float
    arm: str
    detail: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "type": self.type,
            "gesture": self.gesture,
            "time": self.time,
            "arm": self.arm,
            **self.detail,
        }


@dataclass(frozen=True)
class Outcome:
    """Errors (events), per-frame `erroneous` and `error_onset`, and what the model used."""

    events: tuple[Event, ...]
    erroneous: np.ndarray
    error_onset: np.ndarray
    drop_threshold: float
    release_threshold: float
    grasp_time: float | None
    release_time: float | None


def demo_rng(meta: dict[str, Any]) -> np.random.Generator:
    """A generator fixed by the demonstration's identity (seed, subject, trial)."""
    words = [
        int(meta.get("seed", 0)) & 0xFFFFFFFF,
        zlib.crc32(str(meta.get("subject", "")).encode()),
        zlib.crc32(str(meta.get("trial", "")).encode()),
        0x0C0A5E,
    ]
    return np.random.default_rng(words)


def thresholds(meta: dict[str, Any], p: ConsequenceParams) -> tuple[float, float]:
    """(drop, release) thresholds of this demonstration."""
    drop = p.drop_threshold + demo_rng(meta).uniform(-p.drop_spread, p.drop_spread)
    return float(drop), float(drop + p.release_margin)


def gesture_labels(traj: Trajectory) -> np.ndarray:
    """Per-frame gestures: the labels, else the planned boundaries in meta["gestures"]."""
    if traj.gesture is not None:
        return np.asarray(traj.gesture).astype(str)
    out = np.full(len(traj), "", dtype=object)
    for g, (a, b) in (traj.meta.get("gestures") or {}).items():
        out[(traj.t >= a) & (traj.t <= b)] = g
    return out.astype(str)


def _segment(gestures: np.ndarray, i: int) -> slice:
    """The contiguous run of frames around i that carry the same gesture label."""
    g = gestures[i]
    diff = gestures != g
    before = np.flatnonzero(diff[:i])
    after = np.flatnonzero(diff[i:])
    return slice(
        int(before[-1] + 1) if len(before) else 0,
        int(i + after[0]) if len(after) else len(gestures),
    )


def _release_due(traj: Trajectory, g11: np.ndarray) -> float | None:
    """When the release should have happened: the planned jaw opening (meta release_time),
    else the G11 onset."""
    planned = traj.meta.get("release_time")
    if planned:
        return float(planned[0] if isinstance(planned, list | tuple) else planned)
    return float(traj.t[g11[0]]) if len(g11) else None


def consequences(traj: Trajectory, params: ConsequenceParams | None = None) -> Outcome:
    """Decide what happened to the block in this trajectory."""
    p = params or ConsequenceParams()
    meta = dict(traj.meta)
    arm = meta.get("transfer_arm") or sorted(traj.arms)[0]
    drop, release = thresholds(meta, p)
    gestures = gesture_labels(traj)
    jaw = traj.arms[arm].jaw
    tips = world_tool_positions(traj)
    tip = tips[arm]
    block = np.asarray(meta["block"]["position"], dtype=float)
    receptacle = meta["receptacle"]
    in_release = gestures == "G11"
    events: list[Event] = []
    erroneous = np.zeros(len(traj), dtype=bool)
    onset = np.full(len(traj), np.nan)

    def error(kind: str, i: int, seg: slice, due: float | None = None, **detail: Any) -> None:
        t = float(traj.t[i]) if due is None else due
        events.append(Event(kind, str(gestures[seg.start]), t, arm, detail))
        erroneous[seg] = True
        onset[seg] = t

    close = (jaw < p.close_threshold) & ~in_release
    near = np.linalg.norm(tip - block, axis=1) <= p.reach
    grasps = np.flatnonzero(close & near)
    if not len(grasps):
        g2 = np.flatnonzero(gestures == "G2")
        i = int(g2[-1]) if len(g2) else len(traj) - 1
        error("grasp failure", i, _segment(gestures, i))
        return Outcome(tuple(events), erroneous, onset, drop, release, None, None)
    g = int(grasps[0])
    leaves = np.where(in_release, jaw > release, jaw > drop)
    leaves[:g] = False
    out = np.flatnonzero(leaves)
    grasp_t = float(traj.t[g])
    g11 = np.flatnonzero(in_release)
    t_phase_end = float(traj.t[g11[0]]) + p.release_phase_s if len(g11) else None
    due = _release_due(traj, g11)
    i = int(out[0]) if len(out) else len(traj)
    hit = _collision(tips, arm, g, i, float(meta["block"].get("size", 0.0)), p)
    if hit is not None:
        kind, c, detail = hit
        error(kind, c, _segment(gestures, c), **detail)
        return Outcome(tuple(events), erroneous, onset, drop, release, grasp_t, None)
    if not len(out):
        k = int(g11[0]) if len(g11) else len(traj) - 1
        error("dropoff failure", k, _segment(gestures, k), due=due)
        return Outcome(tuple(events), erroneous, onset, drop, release, grasp_t, None)
    if not in_release[i]:
        error("block-drop", i, _segment(gestures, i), opening=float(jaw[i]))
        return Outcome(tuple(events), erroneous, onset, drop, release, grasp_t, None)
    if t_phase_end is not None and traj.t[i] > t_phase_end:  # released late, wherever it was
        k = int(np.flatnonzero(in_release)[0])
        error("dropoff failure", k, _segment(gestures, k), due=due, late_release=float(traj.t[i]))
        return Outcome(tuple(events), erroneous, onset, drop, release, grasp_t, float(traj.t[i]))
    centre = np.asarray(receptacle["position"], dtype=float)
    miss = float(np.linalg.norm(tip[i, :2] - centre[:2]))
    if miss > float(receptacle["radius"]) + p.place_margin:
        error("wrong-place drop", i, _segment(gestures, i), distance=miss)
    return Outcome(tuple(events), erroneous, onset, drop, release, grasp_t, float(traj.t[i]))


def _collision(
    tips: dict[str, np.ndarray], arm: str, grasp: int, leave: int, size: float, p
) -> tuple[str, int, dict[str, float]] | None:
    """(kind, sample, detail) of the first collision before the block leaves the grasper
    (sample `leave`), None without one."""
    tip = tips[arm]
    z_tip = tip[:, 2].copy()
    carried = np.zeros(len(tip), dtype=bool)
    lifted = np.flatnonzero(z_tip[grasp:leave] > z_tip[grasp] + p.lift_height)
    if len(lifted):
        carried[grasp + int(lifted[0]) : leave] = True
    lowest = np.where(carried, z_tip - size / 2.0, z_tip)  # the block hangs below the tip
    table = np.flatnonzero(lowest[:leave] < -p.table_margin)
    others = [tips[a] for a in tips if a != arm]
    gap = np.min([np.linalg.norm(tip - o, axis=1) for o in others], axis=0) if others else None
    near = np.flatnonzero(gap[:leave] < p.arm_clearance) if gap is not None else np.zeros(0, int)
    first = [("table collision", int(table[0]))] if len(table) else []
    first += [("arm collision", int(near[0]))] if len(near) else []
    if not first:
        return None
    kind, c = min(first, key=lambda x: x[1])
    detail = {"height": float(lowest[c])} if kind == "table collision" else {"gap": float(gap[c])}
    return kind, c, detail


def fault_active_labels(traj: Trajectory) -> np.ndarray:
    """Per frame: an injected fault is active (the `fault_active` label, else `fault` != "")."""
    if traj.fault_active is not None:
        return np.asarray(traj.fault_active, dtype=bool)
    return fault_active_from(traj.fault, len(traj))


def label(traj: Trajectory, params: ConsequenceParams | None = None) -> Trajectory:
    """The trajectory with `erroneous`, `error_onset`, `fault_active` and `unsafe` filled and
    meta["errors"] listing the events (each with its causal `fault_onset`, s or None)."""
    out = consequences(traj, params)
    active = fault_active_labels(traj)
    unsafe, onsets = unsafe_labels(traj.t, active, out.erroneous, out.error_onset)
    meta = dict(traj.meta)
    meta["errors"] = [
        e.as_dict() | {"fault_onset": f} for e, f in zip(out.events, onsets, strict=True)
    ]
    meta["consequence"] = {
        "drop_threshold": out.drop_threshold,
        "release_threshold": out.release_threshold,
        "grasp_time": out.grasp_time,
        "release_time": out.release_time,
    }
    return traj.with_labels(
        erroneous=out.erroneous,
        error_onset=out.error_onset,
        fault_active=active,
        unsafe=unsafe,
        meta=meta,
    )
