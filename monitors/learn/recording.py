"""Training and evaluation data for the monitor: one `Recording` per demonstration or trial.

A Recording is what the monitor sees (kinematics, and joints when the source has them) plus
the truth it is judged against (gestures, erroneous flags, error onsets). It is built from a
project MCAP log (simulated or imported) or from a JIGSAWS trial, so the monitor never needs
to know which — and never how faults were made. `group` names what must stay on one side of a
split: the subject/user, and `source` the fault-free demonstration a faulty run came from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from robots.errors import InputError
from twin.kinematics import Twin
from twin.labels import fault_active_from, unsafe_labels
from twin.progress import progress as show_progress
from twin.types import LABEL_NAMES, Kinematics, Trajectory, gesture_array, runs


class DataError(InputError):
    """A data folder the monitor cannot train or evaluate on."""


@dataclass(frozen=True)
class Recording:
    """One stream with its truth. Labels are per sample of `kin.t`."""

    name: str
    kin: Kinematics
    traj: Trajectory | None
    gesture: np.ndarray
    erroneous: np.ndarray
    error_onset: np.ndarray
    subject: str = ""
    trial: int = 0
    source: str = ""  # the fault-free demonstration this run derives from ("" = itself)
    faulty: bool = False  # a fault was injected (some sample has an active fault)
    meta: dict[str, Any] = field(default_factory=dict)
    path: str = ""  # the log it was read from, if any
    kin_is_twin: bool = True  # `kin` is the twin's output for `traj` (or there is no traj)
    # the causal truth (docs/alarms.md), bool per sample; None = derived from the labels
    fault_active: np.ndarray | None = None
    unsafe: np.ndarray | None = None
    # a high-rate recording kept in memory at its model ticks only (`at_ticks`): `sizes` holds
    # what the whole recording's labels say, `full_recording` reads it back from `path`
    ticks_only: bool = False
    sizes: dict[str, dict[str, int]] | None = None

    def __post_init__(self) -> None:
        n = len(self.kin.t)
        if self.fault_active is None:
            object.__setattr__(self, "fault_active", np.zeros(n, dtype=bool))
        if self.unsafe is None:  # no fault information: unsafe from the error's time on
            uns, _ = unsafe_labels(self.kin.t, self.fault_active, self.erroneous, self.error_onset)
            object.__setattr__(self, "unsafe", uns)

    @property
    def t(self) -> np.ndarray:
        return self.kin.t

    @property
    def robots(self) -> dict[str, str] | None:
        return self.traj.robots() if self.traj is not None else None

    @property
    def rate_hz(self) -> float:
        return float(self.meta.get("rate_hz") or 1.0 / np.median(np.diff(self.kin.t)))

    @property
    def samples_hz(self) -> float:
        """The rate of the samples held: the model rate of a ticks-only recording."""
        return float(self.meta["ticks_hz"]) if self.ticks_only else self.rate_hz

    def label_sizes(self) -> dict[str, dict[str, int]]:
        """Per gesture of the whole recording: samples, erroneous samples, segments and
        erroneous segments (`ticks_only`: as counted when it was read)."""
        return self.sizes if self.sizes is not None else label_sizes(self.gesture, self.erroneous)


def label_sizes(gesture: np.ndarray, erroneous: np.ndarray) -> dict[str, dict[str, int]]:
    """Per gesture (unlabelled frames left out): samples, erroneous samples, gesture segments
    and erroneous segments of one label sequence."""
    out: dict[str, dict[str, int]] = {}
    g = np.asarray(gesture)
    for s, e in runs(g):
        name = g[s].item()
        if name == "":
            continue
        d = out.setdefault(name, {"samples": 0, "erroneous": 0, "segments": 0, "err_segments": 0})
        n_err = int(erroneous[s:e].sum())
        d["samples"] += e - s
        d["erroneous"] += n_err
        d["segments"] += 1
        d["err_segments"] += int(n_err > 0)
    return out


def add_sizes(parts: Sequence[dict[str, dict[str, int]]]) -> dict[str, dict[str, int]]:
    """The sum of several `label_sizes` (gestures in first-seen order)."""
    out: dict[str, dict[str, int]] = {}
    for part in parts:
        for g, d in part.items():
            acc = out.setdefault(g, dict.fromkeys(d, 0))
            for key, v in d.items():
                acc[key] += v
    return out


def _labels(n: int, gesture, erroneous, onset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = gesture_array(gesture, n)
    e = np.zeros(n, dtype=bool) if erroneous is None else np.asarray(erroneous, dtype=bool)
    o = np.full(n, np.nan) if onset is None else np.asarray(onset, dtype=float)
    return g, e, o


def causal_labels(
    t: np.ndarray, fault, erroneous: np.ndarray, onset: np.ndarray, given=None, given_unsafe=None
) -> tuple[np.ndarray, np.ndarray]:
    """(fault_active, unsafe) per sample: the log's own labels when it has them, else derived
    from the fault ids and the method's labels (`twin.labels`, the consequence model's rule)."""
    n = len(t)
    active = np.asarray(given, bool) if given is not None else fault_active_from(fault, n)
    if given_unsafe is not None:
        return active, np.asarray(given_unsafe, bool)
    return active, unsafe_labels(t, active, erroneous, onset)[0]


def _source(meta: dict) -> str:
    """The fault-free demonstration a stream derives from: subject and trial of the demo."""
    if "subject" in meta and "trial" in meta:
        return f"{meta['subject']}_T{int(meta['trial']):02d}"
    return str(meta.get("name", ""))


def from_trajectory(traj: Trajectory, name: str = "", kin: Kinematics | None = None) -> Recording:
    """A Recording of a joint-level trajectory (the twin computes its kinematics unless `kin`
    is given; then the monitor's offline path recomputes them from the joints)."""
    given = kin is not None
    kin = kin if given else Twin.for_trajectory(traj).run(traj)
    g, e, o = _labels(len(traj), traj.gesture, traj.erroneous, traj.error_onset)
    meta = dict(traj.meta)
    active, unsafe = causal_labels(traj.t, traj.fault, e, o, traj.fault_active, traj.unsafe)
    return Recording(
        name=name or str(meta.get("name", "")),
        kin=kin,
        traj=traj,
        gesture=g,
        erroneous=e,
        error_onset=o,
        subject=str(meta.get("subject", "")),
        trial=int(meta.get("trial", 0) or 0),
        source=_source(meta),
        faulty=bool(active.any()),
        meta=meta,
        kin_is_twin=not given,
        fault_active=active,
        unsafe=unsafe,
    )


def from_log(path: str | Path, name: str | None = None) -> Recording:
    """A Recording of a project MCAP log: joint-level when it has joints, else kinematics."""
    from twin.logs import read_log

    log = read_log(path)
    name = name or Path(path).stem
    if log.trajectory is not None:
        return replace(from_trajectory(log.trajectory, name), path=str(path))
    g, e, o = _labels(len(log.t), log.gesture, log.erroneous, log.error_onset)
    meta = dict(log.meta)
    active, unsafe = causal_labels(log.t, log.fault, e, o)
    return Recording(
        name=name,
        kin=log.kinematics,
        traj=None,
        gesture=g,
        erroneous=e,
        error_onset=o,
        subject=str(meta.get("subject", meta.get("user", ""))),
        trial=int(meta.get("trial", 0) or 0),
        source=_source(meta),
        faulty=bool(active.any()),
        meta=meta,
        path=str(path),
        fault_active=active,
        unsafe=unsafe,
    )


def from_jigsaws_trial(trial) -> Recording:
    """A Recording of a twin.jigsaws.task.JigsawsTrial (kinematics-level, 30 Hz; no faults, so
    `unsafe` == `erroneous`: no error time inside a gesture)."""
    err = np.asarray(trial.erroneous, dtype=bool)
    return Recording(
        name=trial.name,
        kin=trial.kinematics,
        traj=None,
        gesture=gesture_array(trial.gesture),
        erroneous=err,
        error_onset=np.asarray(trial.error_onset, dtype=float),
        subject=trial.user,
        trial=int(trial.trial),
        meta={"task": trial.task, "rate_hz": 30.0, "user": trial.user, "trial": trial.trial},
        unsafe=err.copy(),
    )


def load_folder(
    path: str | Path, labels: str | None = None, labels_path=None, progress: bool = False
) -> list[Recording]:
    """Recordings of a folder of MCAP logs (a campaign folder: demos/ and runs/), or of a
    JIGSAWS task folder (it has kinematics/)."""
    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: not a folder")
    if (path / "kinematics").is_dir():
        from twin.jigsaws.task import read_task

        if labels is None and (path / "error_labels").is_dir():
            labels = "consensus"
        return [from_jigsaws_trial(t) for t in read_task(path, labels, labels_path)]
    logs = _log_files(path)
    return [
        from_log(p, str(p.relative_to(path).with_suffix("")))
        for p in iter_progress(logs, "reading logs", progress)
    ]


def iter_progress(items: Sequence, desc: str, progress: bool = True, unit: str = "rec") -> Iterator:
    """`twin.progress.progress` over items when progress is on (a bar on a terminal, one
    plain line per step otherwise), plain iteration when it is off."""
    yield from show_progress(items, desc, unit=unit, enabled=progress)


def _log_files(path: Path) -> list[Path]:
    """A folder's MCAP logs: its own, then a campaign's sources (demos/) and faulty runs (runs/)."""
    logs = sorted(path.glob("*.mcap")) + sorted(path.glob("demos/*.mcap"))
    logs += sorted(path.glob("runs/*.mcap"))
    if not logs:
        raise DataError(f"{path}: no .mcap logs and no JIGSAWS kinematics/ folder")
    return logs


# ---------------------------------------------------------------- decimation


def _decimate_traj(traj: Trajectory, k: int) -> Trajectory:
    s = np.s_[::k]
    arms = {a: j.take(s) for a, j in traj.arms.items()}
    labels = {n: (None if getattr(traj, n) is None else getattr(traj, n)[s]) for n in LABEL_NAMES}
    meta = dict(traj.meta) | {"rate_hz": traj.rate_hz / k, "decimated_by": k}
    return Trajectory(traj.t[s], arms, meta=meta, **labels)


def decimate(rec: Recording, k: int) -> Recording:
    """Every k-th sample of a recording (labels kept; the twin recomputes joint-level kin)."""
    if k <= 1:
        return rec
    if rec.traj is not None:
        return from_trajectory(_decimate_traj(rec.traj, k), rec.name)
    s = np.s_[::k]
    kin = Kinematics(rec.kin.t[s], {a: x[s] for a, x in rec.kin.arms.items()})
    meta = dict(rec.meta) | {"rate_hz": rec.rate_hz / k, "decimated_by": k}
    return dataclasses.replace(
        rec,
        kin=kin,
        gesture=rec.gesture[s],
        erroneous=rec.erroneous[s],
        error_onset=rec.error_onset[s],
        meta=meta,
        fault_active=rec.fault_active[s],
        unsafe=rec.unsafe[s],
    )


def load_recordings(
    path: str | Path,
    labels: str | None = None,
    labels_path=None,
    decimate_by: int = 1,
    progress: bool = False,
    ticks_hz: float | None = None,
    cluster: Any = None,
) -> list[Recording]:
    """`monitors.learn.recording.load_folder`, optionally keeping every k-th sample while reading (a
    1 kHz campaign is then never held in memory at full rate).

    With `ticks_hz` (the model rate) the faulty runs of a folder of joint logs are kept at
    their model ticks only (`at_ticks`): what training needs of them, ~1/50 of a 1 kHz log;
    `full_recording` reads one back when it is evaluated. Each log is read once here, on
    `cluster` (twin.cluster) when given, so two workers read two logs at a time."""
    path = Path(path)
    if decimate_by < 1:
        raise DataError(f"decimation must be >= 1, got {decimate_by}")
    if (path / "kinematics").is_dir() or not path.is_dir():
        recs = load_folder(path, labels, labels_path, progress)
        return [decimate(r, decimate_by) for r in recs]
    items = [(str(p), str(p.relative_to(path).with_suffix(""))) for p in _log_files(path)]
    if cluster is None:
        return [
            read_recording(it, decimate_by, ticks_hz)
            for it in iter_progress(items, "reading logs", progress)
        ]
    from twin.cluster import map_tasks

    mapped = map_tasks(
        read_recording, items, keys=[name for _, name in items], cluster=cluster,
        shared={"decimate_by": decimate_by, "ticks_hz": ticks_hz}, retries=0,
        progress=progress, desc="reading logs", unit="rec",
    )  # fmt: skip
    if mapped.failures:  # a bad log is the user's error: the first one's message
        name, msg = next(iter(mapped.failures.items()))
        raise DataError(f"{path}: {name}: {msg}")
    return list(mapped.results.values())


def read_recording(
    item: tuple[str, str], decimate_by: int = 1, ticks_hz: float | None = None
) -> Recording:
    """One log (path, name) as `load_recordings` keeps it (module-level: a cluster task)."""
    p, name = item
    rec = _read_full(p, name, decimate_by)
    if ticks_hz is not None and rec.faulty and rec.traj is not None:
        return at_ticks(rec, ticks_hz)
    return rec


def _read_full(p: str, name: str, decimate_by: int) -> Recording:
    from twin.logs import read_log  # (as from_log: the log reader is loaded on use)

    if decimate_by == 1:
        return from_log(p, name)
    log = read_log(p)
    if log.trajectory is not None:
        rec = from_trajectory(_decimate_traj(log.trajectory, decimate_by), name)
        return replace(rec, path=str(p))
    return decimate(from_log(p, name), decimate_by)


def at_ticks(rec: Recording, ticks_hz: float) -> Recording:
    """The recording at its model ticks only (`monitors.types.tick_mask`): kinematics, joints
    and labels of those samples, the whole recording's label sizes, `ticks_only` set. The
    input rate (`rate_hz`) stays the log's; training gets the same ticks from it as from the
    whole recording (its first sample is a tick, so the tick clock reproduces itself)."""
    from monitors.types import tick_mask

    tick = tick_mask(rec.t, ticks_hz)
    kin = Kinematics(rec.kin.t[tick], {a: x[tick] for a, x in rec.kin.arms.items()})
    traj = None if rec.traj is None else take_samples(rec.traj, tick)
    return dataclasses.replace(
        rec,
        kin=kin,
        traj=traj,
        gesture=rec.gesture[tick],
        erroneous=rec.erroneous[tick],
        error_onset=rec.error_onset[tick],
        fault_active=rec.fault_active[tick],
        unsafe=rec.unsafe[tick],
        meta=dict(rec.meta) | {"ticks_hz": float(ticks_hz)},
        ticks_only=True,
        sizes=rec.label_sizes(),
    )


def take_samples(traj: Trajectory, idx: np.ndarray) -> Trajectory:
    """The trajectory at the samples `idx` (indices or a mask): joints, labels, meta."""
    arms = {a: j.take(idx) for a, j in traj.arms.items()}
    labels = {n: (None if getattr(traj, n) is None else getattr(traj, n)[idx]) for n in LABEL_NAMES}
    return Trajectory(traj.t[idx], arms, meta=dict(traj.meta), **labels)


def full_recording(rec: Recording) -> Recording:
    """The whole recording: itself, or (ticks-only) read again from its log, as loaded."""
    if not rec.ticks_only:
        return rec
    return _read_full(rec.path, rec.name, int(rec.meta.get("decimated_by", 1)))
