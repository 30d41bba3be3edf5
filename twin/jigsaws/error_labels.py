"""JIGSAWS executional-error labels in the two formats, keyed by segment.

Both name a segment `<Task>_<User><Trial>_<start>_<end>` (frames as transcribed, 1-based):

- "consensus" (Hutchinson et al. 2022): CSVs `name,label_err1_nor0`, one row per segment;
  the onset of an erroneous segment is its start frame.
- "dsn2020": `failure_timesG<k>.csv` or `failure_times_G<k>.csv`, flat or in per-gesture
  sub-folders `G<k>/` as the authors ship them (`dsn_label_files`); two header lines, then
  Start/End/Remarks triplets per error category; erroneous iff the first Remarks cell is
  `Anomaly`; the onset is the segment start plus the smallest non-zero Start offset (the
  segment start when none is given).

The readers return `{(trial code, start, end): Label}`; twin/jigsaws/task.py puts them on frames.
"""

from __future__ import annotations

import csv
import re
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from twin.jigsaws.files import JigsawsError

LABEL_KINDS = ("consensus", "dsn2020")


class Label(NamedTuple):
    """One segment's error label as a label file gives it."""

    erroneous: bool
    onset_frame: float  # segment start (+ offset), 1-based frames
    gesture: str  # gesture named by the label file, "" when the name carries none
    where: str  # "file:row" for messages


LabelKey = tuple[str, int, int]  # (trial code e.g. "B001", start frame, end frame)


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


def _add_label(out: dict[LabelKey, Label], key: LabelKey, label: Label) -> None:
    # A segment named in several files (per-type files) is erroneous if any file says so;
    # the earliest onset among the erroneous ones wins.
    old = out.get(key)
    if old is None or (label.erroneous and not old.erroneous):
        out[key] = label
    elif label.erroneous and old.erroneous and label.onset_frame < old.onset_frame:
        out[key] = label


def read_consensus_labels(folder: str | Path, task: str) -> dict[LabelKey, Label]:
    """Hutchinson consensus labels from every *.csv directly in `folder` (not sub-folders)."""
    folder = Path(folder)
    files = sorted(folder.glob("*.csv")) if folder.is_dir() else []
    if not files:
        raise JigsawsError(f"{folder}: no consensus label files (*.csv) found")
    pattern = _segment_pattern(task)
    out: dict[LabelKey, Label] = {}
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
            _add_label(out, seg, Label(err, float(seg[1]), gesture, where))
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


def read_dsn_labels(folder: str | Path, task: str) -> dict[LabelKey, Label]:
    """DSN 2020 labels from `failure_times[_]G<k>.csv` in `folder` or its G<k>/ sub-folders."""
    folder = Path(folder)
    files = dsn_label_files(folder)
    if not files:
        raise JigsawsError(
            f"{folder}: no DSN 2020 label files (failure_timesG<k>.csv or failure_times_G<k>.csv,"
            " flat or in G<k>/ sub-folders) found"
        )
    pattern = _segment_pattern(task)
    out: dict[LabelKey, Label] = {}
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
            _add_label(out, seg, Label(erroneous, onset, gesture, where))
    return out
