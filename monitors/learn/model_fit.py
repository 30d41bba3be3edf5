"""Does a model fit the data it is applied to, and which recordings has it seen?

`recording_fingerprint(rec)` hashes a recording's content — its kinematics, joint arrays and
labels — so that two files with the same name and other content differ, and one recording
copied under another name does not. `model_io.fingerprint` stores these per training
recording in monitor.json (`info.data.recordings`); `split_seen` uses them to leave out of
an evaluation exactly the recordings the model was trained on (models written before that
are matched by name, and the evaluation says so). `check_data` refuses data a model was not
made for (robots, arms, features, rate, gestures), as `twin replay` does.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from monitors.learn.model_folder import ModelError, check_compatible
from monitors.learn.recording import Recording
from monitors.monitor import MonitorConfig


def recording_fingerprint(rec: Recording) -> str:
    """sha256 (16 hex digits) of a recording's arrays and labels, not of its name or path."""
    h = hashlib.sha256()

    def add(tag: str, a) -> None:
        a = np.ascontiguousarray(a)
        h.update(f"{tag}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes() if a.dtype.kind != "U" else "\x00".join(a.tolist()).encode())

    add("t", np.asarray(rec.kin.t, float))
    for arm in sorted(rec.kin.arms):
        add(f"kin/{arm}", np.asarray(rec.kin.arms[arm], float))
    if rec.traj is not None:
        for arm in sorted(rec.traj.arms):
            add(f"q/{arm}", np.asarray(rec.traj.arms[arm].q, float))
            add(f"jaw/{arm}", np.asarray(rec.traj.arms[arm].jaw, float))
    add("gesture", np.asarray(rec.gesture).astype(str))
    add("erroneous", np.asarray(rec.erroneous, bool))
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class SeenSplit:
    """The recordings to evaluate, and what was left out and why."""

    test: list[Recording]
    left_out: list[str]  # names of the recordings left out
    by: str  # "content" (fingerprints) or "name" (a model without per-recording fingerprints)

    @property
    def reason(self) -> str:
        n = len(self.left_out)
        if self.by == "content":
            return f"{n} recording(s) left out: same content as the model's training data"
        return (
            f"{n} recording(s) left out: named like the model's training data (the model "
            "stores no content fingerprints; retrain it to match by content)"
        )


def split_seen(info: dict, recs: Sequence[Recording]) -> SeenSplit:
    """Leave out the recordings the model was trained on (by content when it can)."""
    prints = (info.get("data") or {}).get("recordings")
    if isinstance(prints, list):
        seen = set(prints)
        keep = [recording_fingerprint(r) not in seen for r in recs]
        by = "content"
    else:
        names = set(info.get("train_names", []))
        keep = [r.name not in names for r in recs]
        by = "name"
    test = [r for r, k in zip(recs, keep, strict=True) if k]
    left = [r.name for r, k in zip(recs, keep, strict=True) if not k]
    return SeenSplit(test, left, by)


def check_data(config: MonitorConfig, recs: Sequence[Recording], model: str) -> None:
    """ModelError (one message, naming the first misfit) unless every recording fits."""
    for rec in recs:
        check_compatible(config, rec, model=model)


__all__ = ["ModelError", "SeenSplit", "check_data", "recording_fingerprint", "split_seen"]
