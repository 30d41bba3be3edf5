"""Training and evaluation data for the monitor: one `Recording` per demonstration or trial.

A Recording is what the monitor sees (kinematics, and joints when the source has them) plus
the truth it is judged against (gestures, erroneous flags, error onsets). It is built from a
project MCAP log (simulated or imported) or from a JIGSAWS trial, so the monitor never needs
to know which — and never how faults were made. `group` names what must stay on one side of a
split: the subject/user, and `source` the fault-free demonstration a faulty run came from.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from twin.kinematics import Twin
from twin.types import Kinematics, Trajectory


class DataError(ValueError):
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

    @property
    def t(self) -> np.ndarray:
        return self.kin.t

    @property
    def robots(self) -> dict[str, str] | None:
        return self.traj.robots() if self.traj is not None else None

    @property
    def rate_hz(self) -> float:
        return float(self.meta.get("rate_hz") or 1.0 / np.median(np.diff(self.kin.t)))


def _labels(n: int, gesture, erroneous, onset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = np.full(n, "", dtype="<U8") if gesture is None else np.asarray(gesture).astype("<U8")
    e = np.zeros(n, dtype=bool) if erroneous is None else np.asarray(erroneous, dtype=bool)
    o = np.full(n, np.nan) if onset is None else np.asarray(onset, dtype=float)
    return g, e, o


def _source(meta: dict) -> str:
    """The fault-free demonstration a stream derives from: subject and trial of the demo."""
    if "subject" in meta and "trial" in meta:
        return f"{meta['subject']}_T{int(meta['trial']):02d}"
    return str(meta.get("name", ""))


def from_trajectory(traj: Trajectory, name: str = "", kin: Kinematics | None = None) -> Recording:
    """A Recording of a joint-level trajectory (the twin computes its kinematics)."""
    kin = kin if kin is not None else Twin.for_trajectory(traj).run(traj)
    g, e, o = _labels(len(traj), traj.gesture, traj.erroneous, traj.error_onset)
    meta = dict(traj.meta)
    faulty = traj.fault is not None and bool(np.any(np.asarray(traj.fault) != ""))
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
        faulty=faulty,
        meta=meta,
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
        faulty=log.fault is not None and bool(np.any(np.asarray(log.fault) != "")),
        meta=meta,
        path=str(path),
    )


def from_jigsaws_trial(trial) -> Recording:
    """A Recording of a twin.jigsaws.JigsawsTrial (kinematics-level, 30 Hz)."""
    return Recording(
        name=trial.name,
        kin=trial.kinematics,
        traj=None,
        gesture=np.asarray(trial.gesture).astype("<U8"),
        erroneous=np.asarray(trial.erroneous, dtype=bool),
        error_onset=np.asarray(trial.error_onset, dtype=float),
        subject=trial.user,
        trial=int(trial.trial),
        meta={"task": trial.task, "rate_hz": 30.0, "user": trial.user, "trial": trial.trial},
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
        from twin.jigsaws import read_task

        if labels is None and (path / "error_labels").is_dir():
            labels = "consensus"
        return [from_jigsaws_trial(t) for t in read_task(path, labels, labels_path)]
    # a campaign folder keeps the sources in demos/ and the faulty runs in runs/
    logs = sorted(path.glob("*.mcap")) + sorted(path.glob("demos/*.mcap"))
    logs += sorted(path.glob("runs/*.mcap"))
    if not logs:
        raise DataError(f"{path}: no .mcap logs and no JIGSAWS kinematics/ folder")
    return [
        from_log(p, str(p.relative_to(path).with_suffix("")))
        for p in iter_progress(logs, "reading logs", progress)
    ]


def iter_progress(items: Sequence, desc: str, progress: bool = True) -> Iterator:
    """tqdm over items when progress is on (stderr), plain iteration otherwise."""
    if not progress:
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=desc, unit="rec", leave=False)
