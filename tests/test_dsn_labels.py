"""DSN 2020 label folders as the method's authors ship them (twin.jigsaws.task.read_dsn_labels).

Layouts built in tmp_path: flat and per-gesture (G1/ ... ), both file-name spellings
(failure_timesG3.csv, failure_times_G2.csv) and an alternate failure_timesG4_1.csv.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from twin.jigsaws.task import JigsawsError, dsn_label_files, read_dsn_labels

TASK = "Needle_Passing"
HEAD = "Demonstration Name,Cat A,,,Cat B,,\n,Start ,End,Remarks,Start ,End,Remarks\n"


def _write(path: Path, rows: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(HEAD + "".join(r + "\n" for r in rows))


def _shipped(root: Path, flat: bool) -> Path:
    """G2 spelled with '_', G3 without, G4 with an alternate file that says the opposite."""
    files = {
        "G2": ("failure_times_G2.csv", ["Needle_Passing_B001_11_20,0,0,Anomaly,0,0,"]),
        "G3": ("failure_timesG3.csv", ["Needle_Passing_B001_21_30,0,0,0,0,0,"]),
        "G4": ("failure_timesG4.csv", ["Needle_Passing_B001_31_40,0,0,Anomaly,4,6,"]),
    }
    for g, (name, rows) in files.items():
        _write(root / name if flat else root / g / name, rows)
    alt = root / "failure_timesG4_1.csv" if flat else root / "G4" / "failure_timesG4_1.csv"
    _write(
        alt, ["Needle_Passing_B001_31_40,0,0,0,0,0,", "Needle_Passing_B001_41_50,0,0,Anomaly,,,"]
    )
    return alt


def _read(folder: Path) -> tuple[dict, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        labels = read_dsn_labels(folder, TASK)
    return labels, [str(w.message) for w in caught]


@pytest.mark.parametrize("flat", [True, False], ids=["flat", "per-gesture"])
def test_shipped_layouts(tmp_path: Path, flat: bool) -> None:
    alt = _shipped(tmp_path, flat)
    labels, caught = _read(tmp_path)
    assert len(caught) == 1 and str(alt) in caught[0] and "ignored" in caught[0]
    assert "failure_timesG4.csv" in caught[0]  # names the file that is read instead
    assert set(labels) == {("B001", 11, 20), ("B001", 21, 30), ("B001", 31, 40)}
    assert labels[("B001", 11, 20)].erroneous and labels[("B001", 11, 20)].gesture == "G2"
    assert not labels[("B001", 21, 30)].erroneous and labels[("B001", 21, 30)].gesture == "G3"
    g4 = labels[("B001", 31, 40)]  # from failure_timesG4.csv, not the alternate
    assert g4.erroneous and g4.onset_frame == 35.0 and g4.gesture == "G4"


def test_alternate_alone_is_read(tmp_path: Path) -> None:
    _write(tmp_path / "G5" / "failure_timesG5_1.csv", ["Needle_Passing_C002_1_9,0,0,Anomaly,,,"])
    labels, caught = _read(tmp_path)
    assert caught == [] and labels[("C002", 1, 9)].erroneous


def test_file_choice_and_no_files(tmp_path: Path) -> None:
    _shipped(tmp_path, flat=False)
    (tmp_path / "G3" / "notes.csv").write_text("x\n")  # other CSVs are not label files
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        files = dsn_label_files(tmp_path)
    assert {g: p.name for g, p in files.items()} == {
        "G2": "failure_times_G2.csv",
        "G3": "failure_timesG3.csv",
        "G4": "failure_timesG4.csv",
    }
    empty = tmp_path / "empty"
    (empty / "G1").mkdir(parents=True)
    with pytest.raises(JigsawsError, match="failure_timesG<k>.csv or failure_times_G<k>.csv"):
        read_dsn_labels(empty, TASK)
