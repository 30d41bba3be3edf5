"""The plain-text files of a JIGSAWS task folder: kinematics, transcriptions and the meta file.

`kinematics/AllGestures/<Task>_<User><Trial>.txt[.gz]` holds 76 columns at 30 Hz (line i =
frame i, 1-based), `transcriptions/<Task>_<User><Trial>.txt` the `start end Gk` lines
(1-based inclusive frames) and `meta_file_<Task>.txt` the skill and GRS scores. Each reader
checks its format and names the file and line of what it cannot use (`JigsawsError`); the
per-trial objects are built in twin/jigsaws/task.py, the error labels read in
twin/jigsaws/error_labels.py. docs/jigsaws.md has the format facts.
"""

from __future__ import annotations

import gzip
import re
import zlib
from pathlib import Path

import numpy as np

from robots.errors import InputError

RATE_HZ = 30.0
N_COLUMNS = 76
_GESTURE = re.compile(r"^G\d{1,6}$")
_SKILLS = ("N", "I", "E")


class JigsawsError(InputError):
    """A JIGSAWS file that cannot be read; the message names the file and the line or row."""


def _open_text(path: Path) -> str:
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rt", encoding="utf-8") as f:
                return f.read()
        return path.read_text(encoding="utf-8")
    except (OSError, EOFError, UnicodeDecodeError, zlib.error) as exc:  # zlib: a damaged .gz
        raise JigsawsError(f"{path}: cannot read ({exc})") from exc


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
