"""Tests for the JIGSAWS reader (twin/jigsaws/task.py) and `twin import-jigsaws`.

Every format and variant is built here in tmp_path; the test on the real data folder
(/work/shared/data/jigsaws) skips when it is absent.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from twin.jigsaws.task import (
    JigsawsError,
    JigsawsTask,
    loso_folds,
    louo_folds,
    read_consensus_labels,
    read_dsn_labels,
    read_kinematics,
    read_meta,
    read_task,
    read_transcription,
)

TASK = "Needle_Passing"
REAL = Path(os.environ.get("JIGSAWS_DIR", "/work/shared/data/jigsaws"))
CLIP_WARNING = "Needle_Passing_B002: segment G2 16..35 runs past the last frame 30; clipped"
FRAMES = {"B001": 40, "B002": 30, "C001": 25, "C002": 20, "D003": 12}


def _kin_array(code: str, n: int) -> np.ndarray:
    # Distinct values per trial, frame and column so that block offsets are checkable.
    seed = int(code[1:]) + 100 * (ord(code[0]) - 64)
    rng = np.random.default_rng(seed)
    return np.round(rng.normal(size=(n, 76)), 6)


def _write_kin(folder: Path, code: str, gz: bool) -> None:
    text = "".join(
        " ".join(f"{v:15.6f}" for v in row) + " \n" for row in _kin_array(code, FRAMES[code])
    )
    path = folder / f"{TASK}_{code}.txt"
    if gz:
        with gzip.open(f"{path}.gz", "wt") as f:
            f.write(text)
    else:
        path.write_text(text)


@pytest.fixture
def task_dir(tmp_path: Path) -> Path:
    """A small Needle_Passing folder: .txt and .txt.gz, a gap, a segment past the end,
    a trial without transcription, a meta file as the release spells it (tabs, CRLF)."""
    root = tmp_path / TASK
    kin = root / "kinematics" / "AllGestures"
    tr = root / "transcriptions"
    kin.mkdir(parents=True)
    tr.mkdir()
    for code in FRAMES:
        _write_kin(kin, code, gz=code in ("B001", "C002"))
    # B001: gap 21..24 (unlabelled), trailing spaces as in the release.
    (tr / f"{TASK}_B001.txt").write_text("1 10 G1 \n11 20 G2 \n25 40 G3 \n")
    # B002: the last segment runs past frame 30.
    (tr / f"{TASK}_B002.txt").write_text("1 15 G1 \n16 35 G2 \n")
    (tr / f"{TASK}_C002.txt").write_text("2 20 G5 \n")
    (tr / f"{TASK}_D003.txt").write_text("1 12 G1 \n")
    # C001 has no transcription.
    (root / f"meta_file_{TASK}.txt").write_bytes(
        b"Needle_Passing_B001\t\tN\t8\t\t1\t1\t1\t2\t1\t2\r\n"
        b"Needle_Passing_B002\t\tI\t14\t\t2\t2\t2\t3\t2\t3\r\n"
        b"Needle_Passing_C001\t\tE\t25\t\t4\t4\t4\t5\t4\t4\r\n"
    )
    labels = root / "error_labels"
    labels.mkdir()
    # Both spellings of the task, CRLF, the plain two-column layout.
    (labels / "error_NP_G1.csv").write_bytes(
        b"name,label_err1_nor0\r\n"
        b"Needle_Passing_B001_1_10.avi,1\r\n"
        b"NeedlePassing_B002_1_15.avi,0\r\n"
        b"Needle_Passing_D003_1_12.avi,0\r\n"
    )
    # Another release: a leading index column and a full path in the name column.
    (labels / "error_NP_G2.csv").write_text(
        ",name,label_err1_nor0\n"
        "0,/data/jigsaws/Needle_Passing/video/Needle_Passing_B001_11_20.avi,0\n"
        "1,/data/NP/NeedlePassing_B002_16_35.avi,1\n"
    )
    # Per-type files in a sub-folder are not read by default.
    (labels / "Error_specific").mkdir()
    (labels / "Error_specific" / "G1_Needledrop.csv").write_text(
        "name,label_err1_nor0\nNeedlePassing_D003_1_12.avi,1\n"
    )
    return root


@pytest.fixture
def dsn_dir(tmp_path: Path) -> Path:
    """DSN 2020 failure_times files: 3 and 2 categories, empty cells, non-Anomaly remarks."""
    d = tmp_path / "dsn"
    d.mkdir()
    (d / "failure_times_G1.csv").write_text(
        "Demonstration Name,Angle,,,More than one stroke,,,Not along curve,,\n"
        ",Start ,End,Remarks,Start ,End,Remarks,Start ,End,Remarks\n"
        "Needle_Passing_B001_1_10,0,0,Anomaly,5,8,,3,4,\n"
        "Needle_Passing_B002_1_15,0,0,Anomaly,0,0,,0,0,\n"
        "Needle_Passing_D003_1_12,,,,,,,,,\n"
    )
    (d / "failure_times_G2.csv").write_text(
        "Demonstration Name,Needle drop,,,Out of view,,\n"
        ",Start ,End,Remarks,Start ,End,Remarks\n"
        "Needle_Passing_B001_11_20,,,0,2,3,\n"
        "Needle_Passing_B002_16_35,,,Other remark,4,5\n"
        ",,,,,,\n"
    )
    return d


def _read(task_dir: Path, *args) -> dict:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trials = read_task(task_dir, *args)
    return {t.name[len(TASK) + 1 :]: t for t in trials}, [str(w.message) for w in caught]


# ---------------------------------------------------------------- single files


def test_kinematics_txt_and_gz_read_the_same_numbers(task_dir: Path) -> None:
    kin = task_dir / "kinematics" / "AllGestures"
    np.testing.assert_array_equal(
        read_kinematics(kin / f"{TASK}_B001.txt.gz"), _kin_array("B001", 40)
    )
    np.testing.assert_array_equal(read_kinematics(kin / f"{TASK}_B002.txt"), _kin_array("B002", 30))


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1 2 3", r"bad\.txt:2: 3 columns, expected 76"),
        (" ".join(["1"] * 75 + ["x"]), r"bad\.txt:2: column 76 is not a number"),
        (" ".join(["1"] * 75 + ["nan"]), r"bad\.txt:2: column 76 is not finite"),
    ],
)
def test_bad_kinematics_line_is_named(tmp_path: Path, line: str, message: str) -> None:
    p = tmp_path / "bad.txt"
    p.write_text(" ".join(["0.5"] * 76) + "\n" + line + "\n")
    with pytest.raises(JigsawsError, match=message):
        read_kinematics(p)


def test_empty_and_corrupt_kinematics_files(tmp_path: Path) -> None:
    (tmp_path / "e.txt").write_text("\n\n")
    with pytest.raises(JigsawsError, match=r"e\.txt: empty"):
        read_kinematics(tmp_path / "e.txt")
    (tmp_path / "c.txt.gz").write_bytes(b"not gzip at all")
    with pytest.raises(JigsawsError, match=r"c\.txt\.gz: cannot read"):
        read_kinematics(tmp_path / "c.txt.gz")


def test_transcription_trailing_spaces_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "t.txt"
    p.write_text("1 10 G1 \n\n11 20 G12   \n")
    assert read_transcription(p) == [(1, 10, "G1"), (11, 20, "G12")]
    for text, msg in [
        ("1 10 G1 \n5 20 G2 \n", r"t\.txt:2: segment 5\.\.20 overlaps"),
        ("1 10 X1 \n", r"t\.txt:1: expected 'start end Gk'"),
        ("10 1 G1 \n", r"t\.txt:1: bad frame range"),
        ("a 10 G1 \n", r"t\.txt:1: frame numbers must be integers"),
    ]:
        p.write_text(text)
        with pytest.raises(JigsawsError, match=msg):
            read_transcription(p)


def test_meta_file(task_dir: Path, tmp_path: Path) -> None:
    meta = read_meta(task_dir / f"meta_file_{TASK}.txt")
    assert meta["Needle_Passing_B002"] == ("I", 14.0, (2.0, 2.0, 2.0, 3.0, 2.0, 3.0))
    bad = tmp_path / "meta.txt"
    bad.write_text("Needle_Passing_B001\t\tX\t8\t\t1\t1\t1\t2\t1\t2\n")
    with pytest.raises(JigsawsError, match=r"meta\.txt:1: expected"):
        read_meta(bad)


# ---------------------------------------------------------------- trials and labels


def test_trial_values_without_labels(task_dir: Path) -> None:
    trials, _ = _read(task_dir)
    assert sorted(trials) == sorted(FRAMES)
    b1 = trials["B001"]
    assert (b1.name, b1.task, b1.user, b1.trial) == ("Needle_Passing_B001", TASK, "B", 1)
    assert (b1.skill, b1.grs, b1.grs_items) == ("N", 8.0, (1.0, 1.0, 1.0, 2.0, 1.0, 2.0))
    raw = _kin_array("B001", 40)
    k, m = b1.kinematics, b1.master
    np.testing.assert_array_equal(k.t, np.arange(40) / 30.0)
    assert math.isclose(k.t[30], 1.0)
    np.testing.assert_array_equal(m.arms["left"], raw[:, 0:19])
    np.testing.assert_array_equal(m.arms["right"], raw[:, 19:38])
    np.testing.assert_array_equal(k.arms["left"], raw[:, 38:57])
    np.testing.assert_array_equal(k.arms["right"], raw[:, 57:76])
    # Frames 1-10 G1, 11-20 G2, 21-24 unlabelled (the gap), 25-40 G3.
    assert list(b1.gesture) == ["G1"] * 10 + ["G2"] * 10 + [""] * 4 + ["G3"] * 16
    assert b1.gesture_counts() == {"G1": 1, "G2": 1, "G3": 1}
    assert b1.gesture_frames() == {"G1": 10, "G2": 10, "G3": 16}
    assert b1.labels is None and not b1.erroneous.any() and not b1.error_labelled.any()
    assert np.isnan(b1.error_onset).all()
    # Trial without transcription: kept, unlabelled; trial missing from the meta file.
    c1, c2 = trials["C001"], trials["C002"]
    assert not c1.transcribed and (c1.gesture == "").all() and c1.n_frames == 25
    assert c1.skill == "E" and c2.skill == "" and math.isnan(c2.grs) and c2.grs_items == ()


def test_segment_past_the_end_is_clipped_with_a_warning(task_dir: Path) -> None:
    trials, caught = _read(task_dir)
    b2 = trials["B002"]
    assert [(s.gesture, s.start, s.end) for s in b2.segments] == [("G1", 1, 15), ("G2", 16, 30)]
    assert b2.gesture_frames() == {"G1": 15, "G2": 15}
    assert any("Needle_Passing_B002" in w and "clipped" in w for w in caught)
    # A segment that starts after the last frame is dropped, with a warning.
    (task_dir / "transcriptions" / f"{TASK}_D003.txt").write_text("1 12 G1 \n13 20 G2 \n")
    trials, caught = _read(task_dir)
    assert trials["D003"].gesture_counts() == {"G1": 1}
    assert any("Needle_Passing_D003" in w and "dropped" in w for w in caught)


def test_consensus_labels_both_spellings_and_path_variant(task_dir: Path) -> None:
    trials, caught = _read(task_dir, "consensus")
    assert caught == [CLIP_WARNING]  # every label row matched a segment
    b1, b2 = trials["B001"], trials["B002"]
    assert b1.labels == "consensus"
    assert (b1.segments[0].erroneous, b1.segments[0].onset_s) == (True, 0.0)
    assert not b1.segments[1].erroneous and math.isnan(b1.segments[1].onset_s)
    assert b1.erroneous.tolist() == [True] * 10 + [False] * 30
    np.testing.assert_array_equal(b1.error_onset[:10], 0.0)
    assert np.isnan(b1.error_onset[10:]).all()
    # G3 of B001 has no label row: not labelled (and not erroneous).
    assert b1.error_labelled.tolist() == [True] * 20 + [False] * 20
    # B002's erroneous segment 16..35 (NeedlePassing_, full path) is clipped to 16..30.
    assert b2.segments[1] == (
        "G2",
        16,
        30,
        True,
        pytest.approx(15 / 30),
    )
    assert b2.erroneous.tolist() == [False] * 15 + [True] * 15
    np.testing.assert_allclose(b2.error_onset[15:], 0.5)
    # Error_specific/ is a sub-folder: D003 stays normal unless it is read explicitly.
    assert not trials["D003"].erroneous.any()
    trials, _ = _read(task_dir, "consensus", task_dir / "error_labels" / "Error_specific")
    assert trials["D003"].erroneous.all() and not trials["B001"].erroneous.any()


def test_consensus_reader_keys_and_bad_rows(task_dir: Path, tmp_path: Path) -> None:
    labels = read_consensus_labels(task_dir / "error_labels", TASK)
    assert {k: v.erroneous for k, v in labels.items()} == {
        ("B001", 1, 10): True,
        ("B002", 1, 15): False,
        ("D003", 1, 12): False,
        ("B001", 11, 20): False,
        ("B002", 16, 35): True,
    }
    d = tmp_path / "bad"
    d.mkdir()
    (d / "error_NP_G1.csv").write_text("name,label_err1_nor0\nNeedle_Passing_B001_1_10.avi,yes\n")
    with pytest.raises(JigsawsError, match=r"error_NP_G1\.csv:2: label must be 0 or 1"):
        read_consensus_labels(d, TASK)
    (d / "error_NP_G1.csv").write_text("name,label_err1_nor0\nsomething.avi,1\n")
    with pytest.raises(JigsawsError, match=r"error_NP_G1\.csv:2: no <Task>"):
        read_consensus_labels(d, TASK)
    (d / "error_NP_G1.csv").write_text("name,label_err1_nor0\nKnot_Tying_B001_1_10.avi,1\n")
    with pytest.raises(JigsawsError, match=r"error_NP_G1\.csv:2: segment of another task"):
        read_consensus_labels(d, TASK)
    with pytest.raises(JigsawsError, match="no consensus label files"):
        read_consensus_labels(tmp_path / "nowhere", TASK)


def test_dsn2020_labels(task_dir: Path, dsn_dir: Path) -> None:
    trials, caught = _read(task_dir, "dsn2020", dsn_dir)
    assert caught == [CLIP_WARNING]  # every label row matched a segment
    b1, b2 = trials["B001"], trials["B002"]
    assert b1.labels == "dsn2020"
    # B001 1..10: Anomaly; smallest non-zero Start offset is 3 -> onset frame 4 -> 0.1 s.
    assert b1.segments[0].erroneous and b1.segments[0].onset_s == pytest.approx(0.1)
    np.testing.assert_allclose(b1.error_onset[:10], 0.1)
    # B001 11..20: Remarks "0" -> normal, although a later category has a Start offset.
    assert not b1.segments[1].erroneous and math.isnan(b1.segments[1].onset_s)
    # B002 1..15: Anomaly with no offsets -> onset at the segment start (frame 1 = 0 s).
    assert b2.segments[0].erroneous and b2.segments[0].onset_s == 0.0
    # B002 16..35: another remark -> normal; D003 all cells empty -> normal, labelled.
    assert not b2.segments[1].erroneous
    assert not trials["D003"].erroneous.any() and trials["D003"].error_labelled.all()


def test_dsn2020_bad_cells(dsn_dir: Path) -> None:
    p = dsn_dir / "failure_times_G1.csv"
    p.write_text("h\nh\nNeedle_Passing_B001_1_10,0,0,Anomaly,x,8,\n")
    with pytest.raises(JigsawsError, match=r"failure_times_G1\.csv:3: column 5 \(Start\)"):
        read_dsn_labels(dsn_dir, TASK)
    p.write_text("h\nh\nnot a segment,0,0,Anomaly\n")
    with pytest.raises(JigsawsError, match=r"failure_times_G1\.csv:3: column 1 names no"):
        read_dsn_labels(dsn_dir, TASK)


def test_label_options_and_unused_rows(task_dir: Path, dsn_dir: Path) -> None:
    with pytest.raises(JigsawsError, match="need the folder"):
        read_task(task_dir, "dsn2020")
    with pytest.raises(JigsawsError, match="unknown label format"):
        read_task(task_dir, "hutchinson")
    with pytest.raises(JigsawsError, match="error-label folder not found"):
        read_task(task_dir, "consensus", task_dir / "missing")
    with pytest.raises(JigsawsError, match="not a task folder"):
        read_task(task_dir / "transcriptions")
    # A label row naming a segment that is not transcribed is reported, not dropped silently.
    with (task_dir / "error_labels" / "error_NP_G1.csv").open("a") as f:
        f.write("Needle_Passing_C001_1_5.avi,1\n")
    _, caught = _read(task_dir, "consensus")
    assert any("1 label rows name no transcribed segment" in w and "C001" in w for w in caught)


def test_empty_recording_is_skipped_with_a_warning(task_dir: Path) -> None:
    with gzip.open(task_dir / "kinematics" / "AllGestures" / f"{TASK}_C002.txt.gz", "wt"):
        pass
    trials, caught = _read(task_dir)
    assert "C002" not in trials and len(trials) == 4
    assert any("Needle_Passing_C002" in w and "empty" in w for w in caught)


def test_loso_and_louo_folds(task_dir: Path) -> None:
    trials, _ = _read(task_dir)
    ts = list(trials.values())

    def codes(xs):
        return sorted(t.name[-4:] for t in xs)

    loso = {name: (codes(tr), codes(te)) for name, tr, te in loso_folds(ts)}
    assert loso == {
        "loso-1": (["B002", "C002", "D003"], ["B001", "C001"]),
        "loso-2": (["B001", "C001", "D003"], ["B002", "C002"]),
        "loso-3": (["B001", "B002", "C001", "C002"], ["D003"]),
    }
    louo = {name: (codes(tr), codes(te)) for name, tr, te in louo_folds(ts)}
    assert louo == {
        "louo-B": (["C001", "C002", "D003"], ["B001", "B002"]),
        "louo-C": (["B001", "B002", "D003"], ["C001", "C002"]),
        "louo-D": (["B001", "B002", "C001", "C002"], ["D003"]),
    }


def test_task_reads_one_trial_at_a_time(task_dir: Path) -> None:
    task = JigsawsTask(task_dir, "consensus")
    assert task.task == TASK and len(task) == 5 and task.names[0] == "Needle_Passing_B001"
    assert task.read("Needle_Passing_D003").n_frames == 12
    with pytest.raises(JigsawsError, match="no trial"):
        task.read("Needle_Passing_Z009")


# ---------------------------------------------------------------- real data


def _transcription_counts(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            g = line.split()[2]
            counts[g] = counts.get(g, 0) + 1
    return counts


@pytest.mark.skipif(not (REAL / TASK).is_dir(), reason="JIGSAWS data folder absent")
def test_real_needle_passing_matches_transcriptions() -> None:
    trials = read_task(REAL / TASK, "consensus")
    assert len(trials) == len(list((REAL / TASK / "kinematics" / "AllGestures").iterdir()))
    for t in trials:
        tr = REAL / TASK / "transcriptions" / f"{t.name}.txt"
        assert t.gesture_counts() == (_transcription_counts(tr) if tr.exists() else {})
        assert t.kinematics.arms["left"].shape == (t.n_frames, 19)
        # Consensus labels name transcribed segments: erroneous frames carry an onset.
        assert np.isfinite(t.error_onset[t.erroneous]).all()
    assert any(t.erroneous.any() for t in trials)
    assert {t.skill for t in trials if t.transcribed} <= {"N", "I", "E"}


# ---------------------------------------------------------------- CLI


def _messages(path: Path) -> dict[str, list[dict]]:
    from mcap.reader import make_reader

    from twin.logs.binary import message_dict

    out: dict[str, list[dict]] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            binary = schema.encoding == "ros2msg"
            msg = message_dict(schema.name, message.data) if binary else json.loads(message.data)
            out.setdefault(channel.topic, []).append(msg)
    return out


def test_cli_import_writes_logs_and_index(task_dir: Path, tmp_path: Path, capsys) -> None:
    from twin.cli import main

    out = tmp_path / "out"
    assert main(["import-jigsaws", str(task_dir), "--out", str(out), "--labels", "consensus"]) == 0
    summary = capsys.readouterr().out
    assert "5 trials (4 transcribed), 127 frames" in summary and "2 erroneous" in summary
    index = json.loads((out / "index.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"{TASK}_{c}.mcap" for c in FRAMES] + ["index.json"]
    )
    by_name = {e["trial"]: e for e in index["trials"]}
    b1 = by_name["Needle_Passing_B001"]
    assert (b1["user"], b1["supertrial"], b1["skill"], b1["n_frames"]) == ("B", 1, "N", 40)
    assert b1["gestures"] == {"G1": 1, "G2": 1, "G3": 1}
    assert (b1["labelled_segments"], b1["erroneous_segments"]) == (2, 1)
    assert by_name["Needle_Passing_C001"]["gestures"] == {}
    assert index["totals"]["erroneous_segments"] == 2 and len(index["warnings"]) == 1

    msgs = _messages(out / f"{TASK}_B001.mcap")
    raw = _kin_array("B001", 40)
    left = msgs["/robot/left/kinematics"]
    assert len(left) == 40 and len(msgs["/robot/right/kinematics"]) == 40
    assert "/robot/joint_states" not in msgs
    assert left[24]["position"] == raw[24, 38:41].tolist()
    assert msgs["/robot/right/kinematics"][0]["grasper"] == raw[0, 75]
    # Gestures on change: G1 at frame 1, G2 at 11, "" at 21 (the gap), G3 at 25.
    assert [(round(m["t"] * 30) + 1, m["gesture"]) for m in msgs["/labels/gesture"]] == [
        (1, "G1"),
        (11, "G2"),
        (21, ""),
        (25, "G3"),
    ]
    errors = [(round(m["t"] * 30) + 1, m["erroneous"], m["onset"]) for m in msgs["/labels/error"]]
    assert errors == [(1, True, 0.0), (11, False, None)]
    # The project's reader gives back the trial's arrays exactly.
    from twin.logs import read_log

    log = read_log(out / f"{TASK}_B001.mcap")
    with pytest.warns(UserWarning, match="clipped"):
        trial = read_task(task_dir, "consensus")[0]
    np.testing.assert_array_equal(log.kinematics.t, trial.kinematics.t)
    for arm in ("left", "right"):
        np.testing.assert_array_equal(log.kinematics.arms[arm], trial.kinematics.arms[arm])
    assert log.gesture.tolist() == trial.gesture.tolist()
    np.testing.assert_array_equal(log.erroneous, trial.erroneous)
    np.testing.assert_array_equal(log.error_onset, trial.error_onset)
    assert (log.meta["subject"], log.meta["trial"], log.meta["skill"]) == ("B", 1, "N")
    # Untranscribed trial: kinematics only, with their tool poses and /tf for Foxglove.
    assert set(_messages(out / f"{TASK}_C001.mcap")) == {
        "/robot/left/kinematics",
        "/robot/right/kinematics",
        "/robot/left/tool_pose",
        "/robot/right/tool_pose",
        "/tf",
    }
    T = log.tool_poses["left"][1][5]
    np.testing.assert_allclose(T[:3, 3], trial.kinematics.arms["left"][5, :3])


def test_cli_bad_input_exits_2(task_dir: Path, tmp_path: Path, capsys) -> None:
    from twin.cli import main

    out = str(tmp_path / "out")
    assert main(["import-jigsaws", str(tmp_path), "--out", out]) == 2
    assert "not a task folder" in capsys.readouterr().err
    assert main(["import-jigsaws", str(task_dir), "--out", out, "--labels", "dsn2020"]) == 2
    assert "failure_times" in capsys.readouterr().err
    assert main(["import-jigsaws", str(task_dir), "--out", out, "--labels", "a", "b", "c"]) == 2
    (task_dir / "transcriptions" / f"{TASK}_B001.txt").write_text("1 10 G1 \n1 x G2\n")
    assert main(["import-jigsaws", str(task_dir), "--out", out]) == 2
    assert f"{TASK}_B001.txt:2" in capsys.readouterr().err


@pytest.mark.skipif(not (REAL / TASK).is_dir(), reason="JIGSAWS data folder absent")
def test_cli_on_real_trials_matches_transcriptions(tmp_path: Path) -> None:
    """Three real trials, linked (not copied) into a small task folder."""
    from twin.cli import main

    src, root = REAL / TASK, tmp_path / TASK
    (root / "kinematics" / "AllGestures").mkdir(parents=True)
    (root / "transcriptions").mkdir()
    (root / "error_labels").mkdir()
    names = [f"{TASK}_B001", f"{TASK}_D002", f"{TASK}_G001"]  # G001: not transcribed
    for n in names:
        kin = next((src / "kinematics" / "AllGestures").glob(f"{n}.txt*"))
        (root / "kinematics" / "AllGestures" / kin.name).symlink_to(kin)
        if (src / "transcriptions" / f"{n}.txt").exists():
            (root / "transcriptions" / f"{n}.txt").symlink_to(src / "transcriptions" / f"{n}.txt")
    (root / f"meta_file_{TASK}.txt").symlink_to(src / f"meta_file_{TASK}.txt")
    for f in (src / "error_labels").glob("*.csv"):
        (root / "error_labels" / f.name).symlink_to(f)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # label rows of the trials left out are reported
        assert main(["import-jigsaws", str(root), "--out", str(out), "--labels", "consensus"]) == 0
    index = json.loads((out / "index.json").read_text())
    for e in index["trials"]:
        tr = src / "transcriptions" / f"{e['trial']}.txt"
        assert e["gestures"] == (_transcription_counts(tr) if tr.exists() else {})
        msgs = _messages(out / e["file"])
        assert len(msgs["/robot/left/kinematics"]) == e["n_frames"]
    assert sum(e["erroneous_segments"] for e in index["trials"]) > 0
