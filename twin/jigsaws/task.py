"""JIGSAWS trials: a task folder's kinematics, gestures, skill and error labels per trial.

`JigsawsTask(folder, labels)` opens a task folder (kinematics/AllGestures, transcriptions,
meta file, optional error labels) and reads one `JigsawsTrial` at a time; `read_task` reads
them all; `loso_folds` / `louo_folds` are the method's cross-validation splits; `write_log`
and `index_entry` are what `twin import-jigsaws` writes. The file formats are read in
twin/jigsaws/files.py (kinematics, transcriptions, meta) and twin/jigsaws/error_labels.py (the
"consensus" and "dsn2020" error labels); their names are importable from here too.

Frames are converted to seconds at this edge: t = (frame - 1) / 30. The format facts are in
docs/jigsaws.md. Never commit JIGSAWS data or arrays derived from it.
"""

from __future__ import annotations

import gzip
import re
import warnings
import zlib
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from twin.folds import group_folds, one_key_groups
from twin.jigsaws.error_labels import (
    LABEL_KINDS,
    Label,
    LabelKey,
    dsn_label_files,
    read_consensus_labels,
    read_dsn_labels,
)
from twin.jigsaws.files import (
    N_COLUMNS,
    RATE_HZ,
    JigsawsError,
    read_kinematics,
    read_meta,
    read_transcription,
)
from twin.types import N_KIN, Kinematics, Trajectory, changes, gesture_array, gesture_key

__all__ = [
    "LABEL_KINDS",
    "N_COLUMNS",
    "RATE_HZ",
    "Fold",
    "JigsawsError",
    "JigsawsTask",
    "JigsawsTrial",
    "Segment",
    "dsn_label_files",
    "index_entry",
    "log_meta",
    "louo_folds",
    "loso_folds",
    "read_consensus_labels",
    "read_dsn_labels",
    "read_kinematics",
    "read_meta",
    "read_task",
    "read_transcription",
    "read_trial",
    "write_log",
]

# Column offsets of the four 19-variable blocks in a kinematics line.
_BLOCKS = {"master_left": 0, "master_right": 19, "left": 38, "right": 57}
_KIN_NAME = re.compile(r"^(?P<task>.+)_(?P<user>[A-Z])(?P<trial>\d{3})\.txt(?P<gz>\.gz)?$")


class Segment(NamedTuple):
    """One transcribed gesture segment (frames 1-based, inclusive) with its error label."""

    gesture: str
    start: int
    end: int
    erroneous: bool
    onset_s: float  # error onset time (s) when erroneous, NaN otherwise


@dataclass(frozen=True)
class JigsawsTrial:
    """One JIGSAWS recording: PSM kinematics, master kinematics, per-frame labels, skill.

    `kinematics` has arms "left"/"right" (PSM slave sides), `master` the master sides (same
    arm names). `gesture` is "" on unlabelled frames. `erroneous`/`error_onset` come from the
    error labels (all False/NaN when none were read: see `labels`); `error_labelled` marks
    frames whose segment had a label row, so "normal" and "not labelled" can be told apart.
    """

    name: str  # e.g. "Needle_Passing_B001"
    task: str
    user: str  # "B".."I"
    trial: int  # super-trial index 1..5
    skill: str  # "N", "I", "E" or "" when the meta file has no row for the trial
    grs: float  # GRS total, NaN when unknown
    grs_items: tuple[float, ...]  # the six GRS sub-scores (empty when unknown)
    kinematics: Kinematics
    master: Kinematics
    gesture: np.ndarray
    erroneous: np.ndarray
    error_onset: np.ndarray
    error_labelled: np.ndarray
    segments: tuple[Segment, ...]
    path: Path
    labels: str | None = None  # label format that was read, None when none

    @property
    def n_frames(self) -> int:
        return len(self.kinematics)

    @property
    def transcribed(self) -> bool:
        return bool(self.segments)

    def gesture_counts(self) -> dict[str, int]:
        """Number of segments per gesture, in G-number order."""
        return _sorted_gestures(Counter(s.gesture for s in self.segments))

    def gesture_frames(self) -> dict[str, int]:
        """Number of frames per gesture (after clipping to the recording)."""
        return _sorted_gestures(Counter(self.gesture[self.gesture != ""].tolist()))


def _sorted_gestures(c: Counter) -> dict[str, int]:
    return {g: int(c[g]) for g in sorted(c, key=gesture_key)}


# ---------------------------------------------------------------- trials


def _frame_labels(
    n: int, segs: list[Segment], labelled: list[bool]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    gesture = np.full(n, "", dtype=object)
    erroneous = np.zeros(n, dtype=bool)
    onset = np.full(n, np.nan)
    is_labelled = np.zeros(n, dtype=bool)
    for s, lab in zip(segs, labelled, strict=True):
        sl = slice(s.start - 1, s.end)
        gesture[sl] = s.gesture
        is_labelled[sl] = lab
        if s.erroneous:
            erroneous[sl] = True
            onset[sl] = s.onset_s
    return gesture_array(gesture), erroneous, onset, is_labelled


def _clip(name: str, n: int, start: int, end: int, g: str) -> int | None:
    """The segment's end frame cut to the recording's n frames (None: it starts after them)."""
    if end <= n:
        return end
    what = "starts after" if start > n else "runs past"
    warnings.warn(
        f"{name}: segment {g} {start}..{end} {what} the last frame {n}; "
        + ("dropped" if start > n else "clipped"),
        stacklevel=3,
    )
    return None if start > n else n


def read_trial(
    kinematics_path: str | Path,
    transcription_path: str | Path | None = None,
    meta: dict[str, tuple[str, float, tuple[float, ...]]] | None = None,
    labels: dict[LabelKey, Label] | None = None,
    label_kind: str | None = None,
    used: set[LabelKey] | None = None,
) -> JigsawsTrial:
    """One trial from its kinematics file, optional transcription, meta rows and labels.

    `used`, when given, collects the label keys this trial consumed (to report the rest).
    """
    path = Path(kinematics_path)
    m = _KIN_NAME.match(path.name)
    if not m:
        raise JigsawsError(f"{path}: file name is not <Task>_<User><Trial>.txt[.gz]")
    name = f"{m['task']}_{m['user']}{m['trial']}"
    data = read_kinematics(path)
    n = len(data)
    t = np.arange(n) / RATE_HZ
    slave = {a: data[:, o : o + N_KIN].copy() for a, o in _BLOCKS.items() if "master" not in a}
    master = {
        a.split("_")[1]: data[:, o : o + N_KIN].copy() for a, o in _BLOCKS.items() if "master" in a
    }
    rows = read_transcription(transcription_path) if transcription_path else []
    segs, labelled = [], []
    code = f"{m['user']}{m['trial']}"
    for start, end, g in rows:
        key = (code, start, end)  # labels name the segment as transcribed, before clipping
        lab = (labels or {}).get(key)
        if lab is not None:
            if used is not None:
                used.add(key)
            if lab.gesture and lab.gesture != g:
                warnings.warn(
                    f"{lab.where}: labels segment {start}..{end} of {name} as {lab.gesture}, "
                    f"transcription says {g}",
                    stacklevel=2,
                )
        clipped = _clip(name, n, start, end, g)
        if clipped is None:
            continue
        err = bool(lab and lab.erroneous)
        onset = (lab.onset_frame - 1.0) / RATE_HZ if err else float("nan")
        segs.append(Segment(g, start, clipped, err, onset))
        labelled.append(lab is not None)
    gesture, erroneous, onset_arr, is_labelled = _frame_labels(n, segs, labelled)
    skill, grs, items = (meta or {}).get(name, ("", float("nan"), ()))
    return JigsawsTrial(
        name=name,
        task=m["task"],
        user=m["user"],
        trial=int(m["trial"]),
        skill=skill,
        grs=grs,
        grs_items=items,
        kinematics=Kinematics(t, slave),
        master=Kinematics(t.copy(), master),
        gesture=gesture,
        erroneous=erroneous,
        error_onset=onset_arr,
        error_labelled=is_labelled,
        segments=tuple(segs),
        path=path,
        labels=label_kind if labels is not None else None,
    )


class JigsawsTask:
    """A task folder opened for reading: its trial files, meta rows and error labels.

    Iterating reads one trial at a time (so callers can show progress); when the iteration
    ends, label rows that matched no transcribed segment are reported in one warning.
    """

    def __init__(
        self,
        task_dir: str | Path,
        labels: str | None = None,
        labels_path: str | Path | None = None,
    ) -> None:
        self.dir = Path(task_dir)
        kin_dir = self.dir / "kinematics" / "AllGestures"
        if not kin_dir.is_dir():
            raise JigsawsError(f"{self.dir}: no kinematics/AllGestures folder (not a task folder?)")
        self.files = _trial_files(kin_dir)
        if not self.files:
            raise JigsawsError(f"{kin_dir}: no <Task>_<User><Trial>.txt[.gz] kinematics files")
        tasks = {_KIN_NAME.match(p.name)["task"] for p in self.files.values()}
        if len(tasks) > 1:
            raise JigsawsError(f"{kin_dir}: kinematics files of several tasks {sorted(tasks)}")
        self.task = tasks.pop()
        metas = sorted(self.dir.glob("meta_file_*.txt"))
        self.meta = read_meta(metas[0]) if metas else {}
        self.label_kind = labels
        self.labels_path, self.labels = self._load_labels(labels, labels_path)
        self._used: set[LabelKey] = set()

    def _load_labels(
        self, kind: str | None, path: str | Path | None
    ) -> tuple[Path | None, dict[LabelKey, Label] | None]:
        if kind is None:
            if path is not None:
                raise JigsawsError(f"{path}: a labels path needs a label kind {LABEL_KINDS}")
            return None, None
        if kind not in LABEL_KINDS:
            raise JigsawsError(f"unknown label format {kind!r}; expected one of {LABEL_KINDS}")
        if path is None:
            if kind == "dsn2020":
                raise JigsawsError("dsn2020 labels need the folder of failure_times_G*.csv")
            path = self.dir / "error_labels"
        path = Path(path)
        if not path.is_dir():
            raise JigsawsError(f"{path}: error-label folder not found")
        read = read_consensus_labels if kind == "consensus" else read_dsn_labels
        return path, read(path, self.task)

    @property
    def names(self) -> list[str]:
        return list(self.files)

    def __len__(self) -> int:
        return len(self.files)

    def read(self, name: str) -> JigsawsTrial:
        """One trial by name, e.g. "Needle_Passing_B001"."""
        if name not in self.files:
            raise JigsawsError(f"{self.dir}: no trial {name!r}")
        tr = self.dir / "transcriptions" / f"{name}.txt"
        return read_trial(
            self.files[name],
            tr if tr.is_file() else None,
            self.meta,
            self.labels,
            self.label_kind,
            self._used,
        )

    def __iter__(self) -> Iterator[JigsawsTrial]:
        for name in self.names:
            if _is_empty(self.files[name]):
                # The release has one empty recording (Knot_Tying_H002): nothing to read.
                warnings.warn(f"{name}: kinematics file is empty; trial skipped", stacklevel=2)
                continue
            yield self.read(name)
        self._warn_unused()

    def _warn_unused(self) -> None:
        if not self.labels:
            return
        unused = sorted(set(self.labels) - self._used)
        if unused:
            first = self.labels[unused[0]].where
            warnings.warn(
                f"{self.labels_path}: {len(unused)} label rows name no transcribed segment of "
                f"{self.dir} (first: {first}, {unused[0]}); they were not used",
                stacklevel=3,
            )


def _trial_files(kin_dir: Path) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for p in sorted(kin_dir.iterdir()):
        m = _KIN_NAME.match(p.name)
        if not m or not p.is_file():
            continue
        name = f"{m['task']}_{m['user']}{m['trial']}"
        if name in found:
            # Both .txt and .txt.gz: prefer the plain file (as the dataset ships) and say so.
            plain = found[name] if found[name].suffix == ".txt" else p
            warnings.warn(
                f"{name}: both .txt and .txt.gz exist; reading {plain.name}", stacklevel=3
            )
            found[name] = plain
        else:
            found[name] = p
    return found


def _is_empty(path: Path) -> bool:
    if path.stat().st_size == 0:
        return True
    if path.suffix == ".gz":
        try:
            with gzip.open(path, "rb") as f:
                return not f.read(4096).strip()
        except (OSError, EOFError, zlib.error) as exc:
            raise JigsawsError(f"{path}: cannot read ({exc})") from exc
    return False


def read_task(
    task_dir: str | Path, labels: str | None = None, labels_path: str | Path | None = None
) -> list[JigsawsTrial]:
    """Every trial of a task folder, sorted by name.

    `labels`: None (no error labels), "consensus" (default folder `<task_dir>/error_labels`)
    or "dsn2020" (needs `labels_path`, the folder of failure_times_G*.csv).
    """
    return list(JigsawsTask(task_dir, labels, labels_path))


# ---------------------------------------------------------------- cross-validation folds

Fold = tuple[str, list[JigsawsTrial], list[JigsawsTrial]]


def loso_folds(trials: Sequence[JigsawsTrial]) -> Iterator[Fold]:
    """Leave-one-supertrial-out: fold k tests on trial 00k of every user (`twin.folds`).

    Only supertrials that occur make folds. Pass only transcribed trials to train on labels.
    """
    for k, train, test in _folds(trials, lambda t: t.trial):
        yield f"loso-{k}", train, test


def louo_folds(trials: Sequence[JigsawsTrial]) -> Iterator[Fold]:
    """Leave-one-user-out: one fold per user (sorted), testing on all that user's trials."""
    yield from (
        (f"louo-{user}", train, test) for user, train, test in _folds(trials, lambda t: t.user)
    )


def _folds(trials, key):
    groups = one_key_groups(trials, key)
    for i, train, test in group_folds(trials, key, groups):
        yield groups[i][0], train, test


# ---------------------------------------------------------------- logs and index


def log_meta(trial: JigsawsTrial) -> dict:
    """The `twin.meta` record of a trial's log."""
    return {
        "source": "jigsaws",
        "task": trial.task,
        "subject": trial.user,
        "trial": trial.trial,
        "name": trial.name,
        "rate_hz": RATE_HZ,
        "skill": trial.skill,
        "grs": None if np.isnan(trial.grs) else trial.grs,
        "labels": trial.labels or "",
        "file": str(trial.path),
    }


def write_log(trial: JigsawsTrial, path: str | Path, joints: Trajectory | None = None) -> None:
    """One MCAP log: PSM kinematics every frame, labels on change; with `joints` (a
    reconstructed joint stream, twin.jigsaws.reconstruct) also /robot/joint_states every frame."""
    from twin.logs import LogWriter  # imported here: reading JIGSAWS needs no MCAP

    t = trial.kinematics.t.tolist()
    left, right = trial.kinematics.arms["left"], trial.kinematics.arms["right"]
    gestures = trial.gesture.tolist()
    gesture_at = set(changes(gestures)) if trial.transcribed else set()
    onset = np.where(np.isnan(trial.error_onset), -1.0, trial.error_onset).tolist()
    errors = list(zip(trial.erroneous.tolist(), onset, strict=True))
    # No /labels/error where no label row covers the trial: that would claim "normal".
    error_at = set(changes(errors)) if trial.error_labelled.any() else set()
    carried = (["gesture"] if trial.transcribed else []) + (
        ["erroneous", "error_onset"] if trial.error_labelled.any() else []
    )
    grs = "" if np.isnan(trial.grs) else f"{trial.grs:g}"
    info = {"name": trial.name, "skill": trial.skill, "grs": grs}
    meta = log_meta(trial)
    if joints is not None:
        meta |= {"robot": "dvrk", "base_pose": joints.meta.get("base_pose")}
        robots = joints.robots()
        qs = {a: j.q.tolist() for a, j in joints.arms.items()}
        jaws = {a: j.jaw.tolist() for a, j in joints.arms.items()}
    with LogWriter(path, meta, labels=carried, info=info) as w:
        for i, ti in enumerate(t):
            if joints is not None:
                q_i = {a: q[i] for a, q in qs.items()}
                w.joint_states(ti, q_i, {a: j[i] for a, j in jaws.items()}, robots)
            w.kinematics(ti, "left", left[i])
            w.kinematics(ti, "right", right[i])
            w.kinematics_pose(ti, "left", left[i])  # Foxglove: tool poses and /tf
            w.kinematics_pose(ti, "right", right[i])
            # Labels follow the kinematics of their frame, so the file stays in time order.
            if i in gesture_at:
                w.gesture(ti, gestures[i], "truth")
            if i in error_at:
                err, on = errors[i]
                w.error(ti, err, on if on >= 0 else None)


def index_entry(trial: JigsawsTrial, file: str) -> dict:
    """The index.json entry of one imported trial."""
    return {
        "trial": trial.name,
        "user": trial.user,
        "supertrial": trial.trial,
        "skill": trial.skill,
        "grs": None if np.isnan(trial.grs) else trial.grs,
        "n_frames": trial.n_frames,
        "duration_s": trial.n_frames / RATE_HZ,
        "transcribed": trial.transcribed,
        "gestures": trial.gesture_counts(),
        "gesture_frames": trial.gesture_frames(),
        "labelled_segments": int(
            np.count_nonzero([trial.error_labelled[s.start - 1] for s in trial.segments])
        )
        if trial.segments
        else 0,
        "erroneous_segments": sum(s.erroneous for s in trial.segments),
        "file": file,
    }
