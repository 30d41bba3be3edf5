"""Read JIGSAWS task folders (kinematics, gestures, skill, error labels) into per-trial objects.

A task folder holds `kinematics/AllGestures/<Task>_<User><Trial>.txt[.gz]` (76 columns, 30 Hz,
line i = frame i, 1-based), `transcriptions/<Task>_<User><Trial>.txt` (`start end Gk`, 1-based
inclusive frames) and `meta_file_<Task>.txt` (skill and GRS). Executional-error labels come in
two formats, both keyed by the segment name `<Task>_<User><Trial>_<start>_<end>`:

- "consensus" (Hutchinson et al. 2022): CSVs `name,label_err1_nor0`, one row per segment;
  the onset of an erroneous segment is its start frame.
- "dsn2020": `failure_timesG<k>.csv` or `failure_times_G<k>.csv`, flat or in per-gesture
  sub-folders `G<k>/` as the authors ship them (`dsn_label_files`); two header lines, then
  Start/End/Remarks triplets per error category; erroneous iff the first Remarks cell is
  `Anomaly`; the onset is the segment start plus the smallest non-zero Start offset (the
  segment start when none is given).

Frames are converted to seconds at this edge: t = (frame - 1) / 30. The format facts are in
docs/jigsaws.md. Never commit JIGSAWS data or arrays derived from it.
"""

from __future__ import annotations

import csv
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

from robots.errors import InputError
from twin.folds import group_folds, one_key_groups
from twin.types import N_KIN, Kinematics, Trajectory, gesture_array

RATE_HZ = 30.0
N_COLUMNS = 76
LABEL_KINDS = ("consensus", "dsn2020")
# Column offsets of the four 19-variable blocks in a kinematics line.
_BLOCKS = {"master_left": 0, "master_right": 19, "left": 38, "right": 57}
_KIN_NAME = re.compile(r"^(?P<task>.+)_(?P<user>[A-Z])(?P<trial>\d{3})\.txt(?P<gz>\.gz)?$")
_GESTURE = re.compile(r"^G\d{1,6}$")
_SKILLS = ("N", "I", "E")


class JigsawsError(InputError):
    """A JIGSAWS file that cannot be read; the message names the file and the line or row."""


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


class _Label(NamedTuple):
    erroneous: bool
    onset_frame: float  # segment start (+ offset), 1-based frames
    gesture: str  # gesture named by the label file, "" when the name carries none
    where: str  # "file:row" for messages


def _sorted_gestures(c: Counter) -> dict[str, int]:
    return {g: int(c[g]) for g in sorted(c, key=lambda g: (len(g), g))}


def _open_text(path: Path) -> str:
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rt", encoding="utf-8") as f:
                return f.read()
        return path.read_text(encoding="utf-8")
    except (OSError, EOFError, UnicodeDecodeError, zlib.error) as exc:  # zlib: a damaged .gz
        raise JigsawsError(f"{path}: cannot read ({exc})") from exc


# ---------------------------------------------------------------- files


def read_kinematics(path: str | Path) -> np.ndarray:
    """The [N, 76] float array of a kinematics file (.txt or .txt.gz); row i-1 = frame i."""
    path = Path(path)
    lines = _open_text(path).splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise JigsawsError(f"{path}: empty kinematics file")
    rows = [line.split() for line in lines]
    for i, row in enumerate(rows):
        if len(row) != N_COLUMNS:
            raise JigsawsError(f"{path}:{i + 1}: {len(row)} columns, expected {N_COLUMNS}")
    try:
        data = np.array(rows, dtype=np.float64)
    except ValueError:
        for i, row in enumerate(rows):
            for j, cell in enumerate(row):
                try:
                    float(cell)
                except ValueError:
                    raise JigsawsError(
                        f"{path}:{i + 1}: column {j + 1} is not a number: {cell!r}"
                    ) from None
        raise
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):
        i, j = bad[0]
        raise JigsawsError(f"{path}:{i + 1}: column {j + 1} is not finite ({data[i, j]})")
    return data


def read_transcription(path: str | Path) -> list[tuple[int, int, str]]:
    """The (start, end, gesture) lines of a transcription file, checked for order and overlap."""
    path = Path(path)
    out: list[tuple[int, int, str]] = []
    for i, line in enumerate(_open_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        where = f"{path}:{i}"
        if len(parts) != 3 or not _GESTURE.match(parts[2]):
            raise JigsawsError(f"{where}: expected 'start end Gk', got {line.strip()!r}")
        try:
            start, end = int(parts[0]), int(parts[1])
        except ValueError:
            raise JigsawsError(
                f"{where}: frame numbers must be integers: {line.strip()!r}"
            ) from None
        if start < 1 or end < start:
            raise JigsawsError(f"{where}: bad frame range {start}..{end}")
        if out and start <= out[-1][1]:
            raise JigsawsError(
                f"{where}: segment {start}..{end} overlaps or precedes {out[-1][0]}..{out[-1][1]}"
            )
        out.append((start, end, parts[2]))
    return out


def read_meta(path: str | Path) -> dict[str, tuple[str, float, tuple[float, ...]]]:
    """Trial name -> (skill N/I/E, GRS total, six GRS sub-scores) from a meta file."""
    path = Path(path)
    out: dict[str, tuple[str, float, tuple[float, ...]]] = {}
    for i, line in enumerate(_open_text(path).splitlines(), 1):
        # Tab-separated with empty fields (double tabs) and CRLF in the release: split on runs.
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 9 or parts[1] not in _SKILLS:
            raise JigsawsError(
                f"{path}:{i}: expected 'trial skill(N/I/E) GRS and 6 sub-scores', "
                f"got {line.strip()!r}"
            )
        try:
            nums = [float(p) for p in parts[2:]]
        except ValueError:
            raise JigsawsError(
                f"{path}:{i}: GRS scores must be numbers: {line.strip()!r}"
            ) from None
        out[parts[0]] = (parts[1], nums[0], tuple(nums[1:]))
    return out


# ---------------------------------------------------------------- error labels


def _segment_pattern(task: str) -> re.Pattern[str]:
    """`<Task>_<User><Trial>_<start>_<end>` anywhere in a field, task underscores optional."""
    parts = [re.escape(p) for p in task.split("_") if p]
    return re.compile(r"_?".join(parts) + r"_([A-Z]\d{3})_(\d+)_(\d+)", re.IGNORECASE)


_ANY_SEGMENT = re.compile(r"[A-Za-z]+(?:_?[A-Za-z]+)*_[A-Z]\d{3}_\d+_\d+")


def _find_segment(
    cells: Sequence[str], pattern: re.Pattern[str]
) -> tuple[str, int, int] | None | bool:
    """(trial code, start, end) of this task; False when another task's segment; None if none."""
    for cell in cells:
        m = pattern.search(cell)
        if m:
            return m.group(1).upper(), int(m.group(2)), int(m.group(3))
    return False if any(_ANY_SEGMENT.search(c) for c in cells) else None


def _gesture_of(path: Path) -> str:
    m = re.search(r"(?:^|_)(G\d+)(?:_|\.|$)", path.name)
    return m.group(1) if m else ""


def _read_csv(path: Path) -> list[list[str]]:
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            return list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise JigsawsError(f"{path}: cannot read ({exc})") from exc


def _parse_flag(cell: str, where: str) -> bool:
    s = cell.strip().lower()
    if s in ("true", "false"):
        return s == "true"
    try:
        v = float(s)
    except ValueError:
        raise JigsawsError(f"{where}: label must be 0 or 1, got {cell!r}") from None
    if v not in (0.0, 1.0):
        raise JigsawsError(f"{where}: label must be 0 or 1, got {cell!r}")
    return v == 1.0


_LabelKey = tuple[str, int, int]  # (trial code e.g. "B001", start frame, end frame)


def _add_label(out: dict[_LabelKey, _Label], key: _LabelKey, label: _Label) -> None:
    # A segment named in several files (per-type files) is erroneous if any file says so;
    # the earliest onset among the erroneous ones wins.
    old = out.get(key)
    if old is None or (label.erroneous and not old.erroneous):
        out[key] = label
    elif label.erroneous and old.erroneous and label.onset_frame < old.onset_frame:
        out[key] = label


def read_consensus_labels(folder: str | Path, task: str) -> dict[_LabelKey, _Label]:
    """Hutchinson consensus labels from every *.csv directly in `folder` (not sub-folders)."""
    folder = Path(folder)
    files = sorted(folder.glob("*.csv")) if folder.is_dir() else []
    if not files:
        raise JigsawsError(f"{folder}: no consensus label files (*.csv) found")
    pattern = _segment_pattern(task)
    out: dict[_LabelKey, _Label] = {}
    for path in files:
        gesture = _gesture_of(path)
        for r, row in enumerate(_read_csv(path), 1):
            cells = [c for c in row if c.strip()]
            if not cells:
                continue
            where = f"{path}:{r}"
            seg = _find_segment(cells, pattern)
            if seg is None:
                if r == 1:  # the header
                    continue
                raise JigsawsError(f"{where}: no <Task>_<Trial>_<start>_<end> name in {row}")
            if seg is False:
                raise JigsawsError(f"{where}: segment of another task (expected {task}): {row}")
            err = _parse_flag(cells[-1], where)
            _add_label(out, seg, _Label(err, float(seg[1]), gesture, where))
    return out


# DSN 2020 file names as the authors ship them: failure_timesG3.csv, failure_times_G2.csv and
# alternates with a numeric suffix (failure_timesG4_1.csv).
_DSN_NAME = re.compile(r"^failure_times_?(G\d+)(?:_(\d+))?\.csv$", re.IGNORECASE)


def dsn_label_files(folder: str | Path) -> dict[str, Path]:
    """Gesture -> the DSN 2020 label file to read, from a flat folder or one with per-gesture
    sub-folders (G1/ ... G9/). Where a gesture has several files, the one without a numeric
    suffix wins (the first in name order among equals) and a warning names each one ignored.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return {}
    found = sorted(folder.glob("*.csv")) + sorted(folder.glob("*/*.csv"))
    by_gesture: dict[str, list[tuple[int, Path]]] = {}
    for p in found:
        m = _DSN_NAME.match(p.name)
        if m and p.is_file():
            g = "G" + str(int(m.group(1)[1:]))
            by_gesture.setdefault(g, []).append((0 if m.group(2) is None else 1, p))
    out: dict[str, Path] = {}
    for g, files in by_gesture.items():
        files.sort(key=lambda f: f[0])  # stable: name order kept among equals
        out[g] = files[0][1]
        for _, ignored in files[1:]:
            warnings.warn(
                f"{ignored}: a second DSN 2020 label file for {g}; reading {out[g]}, "
                "this one is ignored",
                stacklevel=3,
            )
    return dict(sorted(out.items(), key=lambda kv: int(kv[0][1:])))


def read_dsn_labels(folder: str | Path, task: str) -> dict[_LabelKey, _Label]:
    """DSN 2020 labels from `failure_times[_]G<k>.csv` in `folder` or its G<k>/ sub-folders."""
    folder = Path(folder)
    files = dsn_label_files(folder)
    if not files:
        raise JigsawsError(
            f"{folder}: no DSN 2020 label files (failure_timesG<k>.csv or failure_times_G<k>.csv,"
            " flat or in G<k>/ sub-folders) found"
        )
    pattern = _segment_pattern(task)
    out: dict[_LabelKey, _Label] = {}
    for gesture, path in files.items():
        for r, row in enumerate(_read_csv(path)[2:], 3):  # two header lines
            if not any(c.strip() for c in row):
                continue
            where = f"{path}:{r}"
            seg = _find_segment(row[:1], pattern)
            if seg is None:
                raise JigsawsError(f"{where}: column 1 names no <Task>_<Trial>_<start>_<end>")
            if seg is False:
                raise JigsawsError(f"{where}: segment of another task (expected {task}): {row[0]}")
            erroneous = len(row) > 3 and row[3].strip().lower() == "anomaly"
            offsets = []
            for c in range(1, len(row), 3):  # Start cell of each category triplet
                cell = row[c].strip()
                try:
                    v = float(cell) if cell else 0.0
                except ValueError:
                    raise JigsawsError(
                        f"{where}: column {c + 1} (Start) is not a number: {cell!r}"
                    ) from None
                if v < 0 or not np.isfinite(v):
                    raise JigsawsError(f"{where}: column {c + 1} (Start) is negative: {cell!r}")
                if v > 0:
                    offsets.append(v)
            onset = seg[1] + (min(offsets) if offsets else 0.0)
            _add_label(out, seg, _Label(erroneous, onset, gesture, where))
    return out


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
    labels: dict[_LabelKey, _Label] | None = None,
    label_kind: str | None = None,
    used: set[_LabelKey] | None = None,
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
        self._used: set[_LabelKey] = set()

    def _load_labels(
        self, kind: str | None, path: str | Path | None
    ) -> tuple[Path | None, dict[_LabelKey, _Label] | None]:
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


def _changes(values: list) -> list[int]:
    """Frame indices where a per-frame value starts or changes (always includes 0)."""
    return [i for i in range(len(values)) if i == 0 or values[i] != values[i - 1]]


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
    reconstructed joint stream, twin.reconstruct) also /robot/joint_states every frame."""
    from twin.logs import LogWriter  # imported here: reading JIGSAWS needs no MCAP

    t = trial.kinematics.t.tolist()
    left, right = trial.kinematics.arms["left"], trial.kinematics.arms["right"]
    gestures = trial.gesture.tolist()
    gesture_at = set(_changes(gestures)) if trial.transcribed else set()
    onset = np.where(np.isnan(trial.error_onset), -1.0, trial.error_onset).tolist()
    errors = list(zip(trial.erroneous.tolist(), onset, strict=True))
    # No /labels/error where no label row covers the trial: that would claim "normal".
    error_at = set(_changes(errors)) if trial.error_labelled.any() else set()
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
