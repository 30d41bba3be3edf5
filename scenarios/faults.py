"""Fault injection: apply a `Scenario` to a fault-free `Trajectory`, the way the method does.

Signal faults change what the arm is commanded to do: `grasper_angle` and `joint:<name>` act
on the joint stream, `cartesian` perturbs the commanded tool pose and maps it back to joints
through the twin's IK (warm-started, over the fault window only). Packet faults change what
arrives: `noise` adds Gaussian noise, `freeze` repeats the last value received before the
window, `delay` makes the stream lag, `drop` loses samples (they are removed: the log records
only what arrived, so the timestamps have a gap). Signal faults apply in file order, then the
packet faults (noise, freeze, delay, drop). Joints are clipped to the robot's limits and the
number of clipped samples is recorded in meta["fault_notes"].
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from typing import Any

import numpy as np

import robots
from scenarios.schema import Fault, Number, Scenario, ScenarioError, Value, Window
from twin.fk import batch_poses
from twin.ik import IK
from twin.types import LABEL_NAMES, Trajectory

REFERENCE_RATE_HZ = 1000.0  # ramp steps theta are per sample at the Raven's 1 kHz
IK_RATE_HZ = 200.0  # Cartesian faults solve IK at most this often (see _cartesian)


@lru_cache(maxsize=8)
def _robot(name: str) -> robots.Robot:
    return robots.load(name)


@lru_cache(maxsize=8)
def _ik(name: str) -> IK:
    # Looser than the defaults: 1 µm / 10 µrad is far below any fault size and halves the work.
    return IK(_robot(name), tol_position=1e-6, tol_rotation=1e-5, max_iterations=20)


def _where(scn: Scenario, f: Fault, key: str = "") -> str:
    return f"{scn.source}: {f.path}{'.' + key if key else ''}"


def _draw(x: Number, rng: np.random.Generator) -> float:
    """A number as given, or one uniform draw from a [low, high] range."""
    if isinstance(x, tuple):
        return float(rng.uniform(x[0], x[1]))
    return float(x)


def gesture_span(traj: Trajectory, gesture: str) -> tuple[float, float] | None:
    """(onset, end) in s of the first segment labelled `gesture` (labels, else planned meta)."""
    if traj.gesture is not None:
        idx = np.flatnonzero(traj.gesture == gesture)
        if len(idx):
            stop = idx[0] + int(np.argmin(np.append(traj.gesture[idx[0] :] == gesture, False)))
            return float(traj.t[idx[0]]), float(traj.t[stop - 1])
    planned = traj.meta.get("gestures") or {}
    if gesture in planned:
        a, b = planned[gesture]
        return float(a), float(b)
    return None


def window_times(traj: Trajectory, w: Window, where: str = "window") -> tuple[float, float]:
    """The window as absolute times [t0, t1) on the trajectory's clock."""
    t0 = float(traj.t[0])
    if w.kind == "fraction":
        return t0 + w.start * traj.duration, t0 + w.end * traj.duration
    if w.kind == "time":
        return t0 + w.start, t0 + w.end
    span = gesture_span(traj, w.gesture)
    if span is None:
        raise ScenarioError(f"{where}.at: the trajectory has no gesture {w.gesture}")
    start = span[0] + w.offset
    return start, (span[1] if w.duration is None else start + w.duration)


def _resolve_arm(traj: Trajectory, arm: str, where: str) -> list[str]:
    if arm == "both":
        return sorted(traj.arms)
    if arm in ("transfer", "other"):
        carrier = traj.meta.get("transfer_arm")
        if carrier not in traj.arms:
            raise ScenarioError(f"{where}: arm {arm!r} needs meta transfer_arm, got {carrier!r}")
        if arm == "transfer":
            return [carrier]
        others = [a for a in sorted(traj.arms) if a != carrier]
        if not others:
            raise ScenarioError(f"{where}: arm 'other': the trajectory has one arm only")
        return others[:1]
    if arm not in traj.arms:
        raise ScenarioError(f"{where}: the trajectory has no arm {arm!r} (has {sorted(traj.arms)})")
    return [arm]


# ---------------------------------------------------------------- signal faults


def _apply_value(x: np.ndarray, v: Value, amount: float, rate_hz: float) -> np.ndarray:
    """The faulty version of signal x (one window) for a ramp, offset or jump."""
    if v.kind == "offset":
        return x + amount
    if v.kind == "jump":
        return np.full_like(x, amount)
    step = v.theta * REFERENCE_RATE_HZ / rate_hz  # same speed in rad/s at every rate
    start = x[0]
    k = np.arange(1, len(x) + 1)
    return start + np.sign(amount - start) * np.minimum(k * step, abs(amount - start))


def _cartesian(
    traj: Trajectory, q: np.ndarray, arm: str, f: Fault, delta: float, sl: slice, rate_hz: float
) -> tuple[np.ndarray, int]:
    """Joints that put the tool at the commanded pose shifted by the deviation (via IK)."""
    robot = _robot(traj.arms[arm].robot)
    d = np.full(3, 1.0 / np.sqrt(3.0)) if f.direction is None else np.asarray(f.direction)
    if f.frame == "world":
        base = np.asarray((traj.meta.get("bases") or {}).get(arm, np.eye(4)), dtype=float)
        d = base[:3, :3].T @ d  # world direction expressed in the arm's base frame
    n = sl.stop - sl.start
    if f.value.kind == "ramp":
        step = f.value.theta * REFERENCE_RATE_HZ / rate_hz
        mag = np.minimum(np.arange(1, n + 1) * step, delta)
    else:
        mag = np.full(n, delta)
    # IK on a grid of at most IK_RATE_HZ (always including the window's ends); the joint
    # change it finds is smooth (the deviation is constant or ramps), so it is interpolated to
    # the other samples and added to the commanded joints, which keep their tremor and noise.
    stride = max(1, int(rate_hz // IK_RATE_HZ))
    grid = np.unique(np.append(np.arange(0, n, stride), n - 1))
    if f.value.kind == "ramp":  # the ramp's knee must be a grid point too
        grid = np.unique(np.append(grid, min(n - 1, max(0, int(np.ceil(delta / step)) - 1))))
    base_q = q[sl][grid]
    targets = batch_poses(robot, base_q)
    targets[:, :3, 3] += mag[grid, None] * d
    Q, results = _ik(robot.name).track(targets, q[sl.start])
    dq = Q - base_q
    k = np.arange(n)
    change = np.stack([np.interp(k, grid, dq[:, j]) for j in range(dq.shape[1])], axis=1)
    return q[sl] + change, sum(not r.success for r in results)


def _signal_fault(
    traj: Trajectory,
    scn: Scenario,
    f: Fault,
    qs: dict[str, np.ndarray],
    jaws: dict[str, np.ndarray],
    sl: slice,
    rng: np.random.Generator,
    notes: dict[str, Any],
) -> dict[str, Any]:
    arm = _resolve_arm(traj, f.arm, _where(scn, f, "arm"))[0]
    amount = _draw(f.value.amount, rng)
    if sl.stop <= sl.start:
        return {"arm": arm, "amount": amount}
    rate = traj.rate_hz
    if f.target == "grasper_angle":
        jaws[arm][sl] = _apply_value(jaws[arm][sl], f.value, amount, rate)
    elif f.target == "joint":
        names = _robot(traj.arms[arm].robot).joint_names
        if f.joint not in names:
            raise ScenarioError(f"{_where(scn, f, 'target')}: expected a joint of {names}")
        j = names.index(f.joint)
        qs[arm][sl, j] = _apply_value(qs[arm][sl, j], f.value, amount, rate)
    else:
        Q, failures = _cartesian(traj, qs[arm], arm, f, amount, sl, rate)
        qs[arm][sl] = Q
        notes["ik_failures"] = notes.get("ik_failures", 0) + failures
    return {"arm": arm, "amount": amount}


# ---------------------------------------------------------------- packet faults


def _packet_fault(
    traj: Trajectory,
    scn: Scenario,
    f: Fault,
    qs: dict[str, np.ndarray],
    jaws: dict[str, np.ndarray],
    sl: slice,
    rng: np.random.Generator,
    keep: np.ndarray,
) -> dict[str, Any]:
    arms = _resolve_arm(traj, f.arm, _where(scn, f, "arm"))
    n = sl.stop - sl.start
    info: dict[str, Any] = {"arm": arms if len(arms) > 1 else arms[0]}
    if f.target == "noise":
        sigma = f.sigma if isinstance(f.sigma, tuple) and len(f.sigma) == 6 else _draw(f.sigma, rng)
        info["sigma"] = list(sigma) if isinstance(sigma, tuple) else sigma
        for a in arms:
            qs[a][sl] += rng.normal(0.0, 1.0, (n, qs[a].shape[1])) * np.asarray(sigma)
            if f.sigma_jaw > 0:
                jaws[a][sl] += rng.normal(0.0, f.sigma_jaw, n)
    elif f.target == "freeze" and n > 0:
        last = max(sl.start - 1, 0)  # the last sample received before the window, repeated
        for a in arms:
            qs[a][sl] = qs[a][last]
            jaws[a][sl] = jaws[a][last]
    elif f.target == "delay" and n > 0:
        t = traj.t
        src = np.searchsorted(t, t[sl] - f.delay + 1e-9, side="right") - 1  # 1 ns: rounding
        src = np.maximum(src, max(sl.start - 1, 0))  # nothing newer has arrived yet
        for a in arms:
            qs[a][sl] = qs[a][src]
            jaws[a][sl] = jaws[a][src]
        info["delay_s"] = f.delay
    elif f.target == "drop":
        lost = rng.random(n) < f.probability
        keep[sl] &= ~lost
        info["dropped"] = int(lost.sum())
    return info


_PACKET_ORDER = {"noise": 0, "freeze": 1, "delay": 2, "drop": 3}


def _clip(traj: Trajectory, qs: dict, jaws: dict) -> dict[str, int]:
    """Clip to the joint and jaw limits; return the number of clipped samples per arm."""
    clipped = {}
    for arm, a in traj.arms.items():
        r = _robot(a.robot)
        q = np.clip(qs[arm], r.lower, r.upper)
        jaw = np.clip(jaws[arm], r.jaw_lower, r.jaw_upper)
        hit = np.any(q != qs[arm], axis=1) | (jaw != jaws[arm])
        qs[arm], jaws[arm] = q, jaw
        clipped[arm] = int(hit.sum())
    return clipped


def inject(traj: Trajectory, scenario: Scenario, rng: np.random.Generator) -> Trajectory:
    """The faulty trajectory: joints changed by the scenario's faults, `fault` labels per frame
    (active fault ids joined by "+", "" where none), `fault_active` (fault != "") and
    meta["scenario"] recording what was drawn. All random draws come from `rng`, in fault
    order. The error labels (erroneous, error_onset, unsafe) are left to the consequence
    model (`scenarios.consequence.label`)."""
    qs = {arm: a.q.astype(float, copy=True) for arm, a in traj.arms.items()}
    jaws = {arm: a.jaw.astype(float, copy=True) for arm, a in traj.arms.items()}
    n = len(traj)
    active = np.zeros((len(scenario.faults), n), dtype=bool)
    slices = []
    for i, f in enumerate(scenario.faults):
        t0, t1 = window_times(traj, f.window, _where(scenario, f, "window"))
        i0, i1 = np.searchsorted(traj.t, [t0, t1], side="left")
        slices.append((slice(int(i0), int(i1)), t0, t1))
        active[i, i0:i1] = True
    notes: dict[str, Any] = {}
    record: list[dict[str, Any]] = [{} for _ in scenario.faults]
    keep = np.ones(n, dtype=bool)
    order = sorted(
        range(len(scenario.faults)),
        key=lambda i: (
            scenario.faults[i].target in _PACKET_ORDER,
            _PACKET_ORDER.get(scenario.faults[i].target, 0),
            i,
        ),
    )
    for i in order:
        f = scenario.faults[i]
        sl = slices[i][0]
        if f.target in _PACKET_ORDER:
            info = _packet_fault(traj, scenario, f, qs, jaws, sl, rng, keep)
        else:
            info = _signal_fault(traj, scenario, f, qs, jaws, sl, rng, notes)
        record[i] = {
            "id": f.id,
            "target": f.target + (f":{f.joint}" if f.joint else ""),
            "window_s": [slices[i][1], slices[i][2]],
            **info,
        }
        if f.value is not None:
            record[i]["value"] = {"kind": f.value.kind, "theta": f.value.theta}
    notes["clipped"] = _clip(traj, qs, jaws)
    fault = _fault_labels(traj, scenario, active)
    meta = dict(traj.meta)
    meta["scenario"] = {
        "id": scenario.id,
        "description": scenario.description,
        "source": scenario.source,
        "faults": record,
    }
    meta["fault_notes"] = notes
    arms = {arm: replace(a, q=qs[arm], jaw=jaws[arm]) for arm, a in traj.arms.items()}
    out = Trajectory(
        traj.t.copy(), arms, traj.gesture, fault=fault, meta=meta, fault_active=fault != ""
    )
    return out if keep.all() else _keep(out, keep)


def _fault_labels(traj: Trajectory, scn: Scenario, active: np.ndarray) -> np.ndarray:
    ids = np.array([f.id for f in scn.faults], dtype=object)
    base = np.full(len(traj), "", dtype=object) if traj.fault is None else traj.fault.astype(object)
    out = base.copy()
    for col in np.flatnonzero(active.any(axis=0)):
        names = ([base[col]] if base[col] else []) + list(ids[active[:, col]])
        out[col] = "+".join(names)
    return out.astype(str)


def _keep(traj: Trajectory, keep: np.ndarray) -> Trajectory:
    """The trajectory with only the samples that arrived (drop faults)."""
    arms = {k: a.take(keep) for k, a in traj.arms.items()}
    cut = {n: (None if getattr(traj, n) is None else getattr(traj, n)[keep]) for n in LABEL_NAMES}
    return Trajectory(traj.t[keep], arms, meta=traj.meta, **cut)
