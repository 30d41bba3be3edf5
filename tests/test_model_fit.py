"""`twin evaluate --models`: a model that does not fit the data exits 2, recordings the model
has seen are found by content (not by name), the report says how the model was trained, and
`--fallback envelope` stands in for a missing or damaged model folder."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from monitors.learn.model_fit import recording_fingerprint, split_seen
from monitors.learn.recording import load_folder
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from twin.cli import main
from twin.logs import write_trajectory

ROOT = Path(__file__).resolve().parents[1]


def _campaign(root: Path, seed: int) -> Path:
    """2 demonstrations + 2 faulty runs, named as every campaign names them."""
    (root / "demos").mkdir(parents=True)
    (root / "runs").mkdir()
    scn = load_scenario(ROOT / "scenarios/library/grasper_g5.yaml")
    for k, s in enumerate((1, 2)):
        d = simulate_demo("raven2", s, 1, demo_rng(seed, s, 1), rate_hz=100.0,
                          duration_s=10.0, seed=seed)  # fmt: skip
        write_trajectory(root / "demos" / f"S{s}_T01.mcap", label(d))
        faulty = label(inject(d, scn, np.random.default_rng(seed * 10 + k)))
        write_trajectory(root / "runs" / f"{k:04d}.mcap", faulty)
    return root


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path, Path]:
    tmp = tmp_path_factory.mktemp("fit")
    first, second = _campaign(tmp / "a", 0), _campaign(tmp / "b", 1)
    models = tmp / "models"
    argv = ["train", str(first), "--out", str(models), "--size", "tiny", "--context-epochs", "1",
            "--detector-epochs", "1", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    return first, second, models


def _evaluate(data, models, out, *extra) -> int:
    return main(["evaluate", str(data), "--models", str(models), "--out", str(out), "--quiet",
                 *extra])  # fmt: skip


def test_fingerprint_follows_content_not_name(trained):
    first, second, _ = trained
    a, b = load_folder(first), load_folder(second)
    assert [r.name for r in a] == [r.name for r in b]  # same names ...
    assert {recording_fingerprint(r) for r in a}.isdisjoint(map(recording_fingerprint, b))
    renamed = dataclasses.replace(a[0], name="elsewhere/other")
    assert recording_fingerprint(renamed) == recording_fingerprint(a[0])


def test_same_names_other_content_is_evaluated(trained, tmp_path, capsys):
    first, second, models = trained
    doc = json.loads((models / "monitor.json").read_text())
    assert len(doc["info"]["data"]["recordings"]) == 4
    assert _evaluate(first, models, tmp_path / "r1") == 2  # every recording seen
    assert "training set" in capsys.readouterr().err
    assert _evaluate(second, models, tmp_path / "r2") == 0
    out = capsys.readouterr().out
    assert "0 recording(s) left out: same content" in out
    res = json.loads((tmp_path / "r2" / "results.json").read_text())
    p = res["protocol"]
    assert p["n_test_recordings"] == 4 and p["left_out_as_trained_on"] == 0
    # how the model was trained, not this command's defaults (60 / 15 epochs)
    assert p["train_config"]["context_epochs"] == 1 and p["train_config"]["detector_epochs"] == 1
    assert "'context_epochs': 1" in (tmp_path / "r2" / "report.md").read_text()


def test_partly_seen_data_says_how_many_were_left_out(trained):
    first, second, models = trained
    info = json.loads((models / "monitor.json").read_text())["info"]
    recs = load_folder(first)[:1] + load_folder(second)
    split = split_seen(info, recs)
    assert len(split.test) == 4 and split.left_out == [recs[0].name]
    assert split.reason.startswith("1 recording(s) left out: same content")


def test_model_for_another_rate_exits_2_with_one_message(trained, tmp_path, capsys):
    _, second, models = trained
    assert _evaluate(second, models, tmp_path / "r", "--decimate", "4") == 2  # 25 Hz data
    err = capsys.readouterr().err
    assert "trained at 100 Hz input" in err and "25 Hz" in err
    assert err.count("error") == 1 and "Traceback" not in err and not (tmp_path / "r").exists()


@pytest.mark.parametrize("damage", ["missing", "bad_json", "bad_weights"])
def test_fallback_envelope_on_a_missing_or_damaged_model(trained, tmp_path, capsys, damage):
    _, second, models = trained
    broken = tmp_path / "m"
    if damage != "missing":
        broken.mkdir()
        for f in models.iterdir():
            (broken / f.name).write_bytes(f.read_bytes())
        if damage == "bad_json":
            (broken / "monitor.json").write_text("{not json")
        else:
            (broken / "classifier.pt").write_bytes(b"\x00garbage" * 10)
    assert _evaluate(second, broken, tmp_path / "r0") == 2
    assert "error:" in capsys.readouterr().err
    assert _evaluate(second, broken, tmp_path / "r1", "--fallback", "envelope") == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "robot envelope rules only" in err and "Traceback" not in err
    res = json.loads((tmp_path / "r1" / "results.json").read_text())
    assert set(res["setups"]) == {"envelope"} and res["protocol"]["fallback"] == "envelope"


def test_replay_falls_back_to_the_envelope_only_when_asked(trained, tmp_path, capsys):
    first, _, models = trained
    log = str(first / "runs" / "0000.mcap")
    missing = str(tmp_path / "no_models")
    assert main(["replay", log, "--fast", "--quiet", "--models", missing]) == 2
    assert "not a model folder" in capsys.readouterr().err
    argv = ["replay", log, "--fast", "--quiet", "--models", missing, "--fallback", "envelope"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "twin replay: warning:" in captured.err and "not a model folder" in captured.err
    assert "alarms" in captured.out
    # a model that loads is used as usual (the flag changes nothing then)
    assert main(["replay", log, "--fast", "--quiet", "--models", str(models),
                 "--fallback", "envelope"]) == 0  # fmt: skip
    assert "warning" not in capsys.readouterr().err
