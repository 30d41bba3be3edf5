"""`twin evaluate` and monitors.evaluation.evaluate: the protocol runs on held-out data only,
writes the
report, the plots and results.json with the stable keys, and bad input exits 2.

The data are a tiny simulated campaign built here: 4 Raven II Block Transfer demonstrations
(2 subjects, 100 Hz, 12 s) and a grasper fault in G5 injected into each, as MCAP logs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from monitors.evaluation import evaluate as E
from monitors.learn.recording import load_folder
from monitors.learn.train import TrainConfig
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from twin.cli import main
from twin.jsonio import to_jsonable
from twin.logs import write_trajectory

ROOT = Path(__file__).resolve().parents[1]
SETUP_KEYS = set(E.SETUP_KEYS)
GESTURE_KEYS = set(E.GESTURE_KEYS)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("camp")
    (root / "demos").mkdir()
    (root / "runs").mkdir()
    scn = load_scenario(ROOT / "scenarios/library/grasper_g5.yaml")
    k = 0
    for s in (1, 2):
        for trial in (1, 2):
            d = simulate_demo("raven2", s, trial, demo_rng(0, s, trial), rate_hz=100.0,
                              duration_s=12.0, seed=0)  # fmt: skip
            write_trajectory(root / "demos" / f"S{s}_T{trial:02d}.mcap", label(d))
            faulty = label(inject(d, scn, np.random.default_rng(k)))
            write_trajectory(root / "runs" / f"{k:04d}.mcap", faulty)
            k += 1
    return root


@pytest.fixture(scope="module")
def evaluated(campaign, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("report")
    argv = [
        "evaluate", str(campaign), "--split", "kfold", "--folds", "2", "--size", "tiny",
        "--context-epochs", "2", "--detector-epochs", "1", "--setups", "all",
        "--out", str(out), "--json", str(out / "copy.json"), "--quiet",
    ]  # fmt: skip
    assert main(argv) == 0
    return out, json.loads((out / "results.json").read_text())


def test_writes_report_plots_and_stable_keys(evaluated):
    out, res = evaluated
    assert set(res["setups"]) == set(E.SETUPS)
    for setup, d in res["setups"].items():
        assert SETUP_KEYS <= set(d), setup
        for k in ("auc", "tpr", "tnr"):
            assert d[k] is None or 0.0 <= d[k] <= 1.0
    assert GESTURE_KEYS <= set(res["gesture"])
    assert 0.0 <= res["gesture"]["accuracy"] <= 1.0
    assert res["protocol"]["split"] == "kfold" and res["protocol"]["n_folds"] == 2
    assert json.loads((out / "copy.json").read_text()) == res
    for png in ("roc_curves", "timeline", "reaction_times", "jsd_heatmap", "markov_chain"):
        assert (out / f"{png}.png").stat().st_size > 1000, png
    report = (out / "report.md").read_text()
    for heading in ("Gesture classification", "Erroneous-gesture classification per setup",
                    "Per gesture: train/test sizes", "The whole pipeline per setup",
                    "effects per gesture", "Definitions"):  # fmt: skip
        assert heading in report
    assert "(5) hybrid" in report and "roc_curves.png" in report


def markdown_tables(text: str) -> list[list[str]]:
    """The markdown tables of a text: each a list of its row lines (header first)."""
    tables, rows = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            rows.append(line)
        elif rows:
            tables.append(rows)
            rows = []
    return tables


def cells(row: str) -> int:
    return len(row.strip().strip("|").split("|"))


def test_every_report_table_has_as_many_cells_in_each_row(evaluated):
    out, _ = evaluated
    tables = markdown_tables((out / "report.md").read_text())
    assert len(tables) >= 5
    for rows in tables:
        assert set(rows[1].replace("|", "")) <= set("-: "), rows[:2]  # a delimiter row
        counts = {cells(r) for r in rows}
        assert len(counts) == 1, f"cells per row {sorted(counts)} in table {rows[0]!r}"


def test_metrics_come_from_held_out_recordings_only(evaluated, campaign):
    _, res = evaluated
    tests, trains = res["protocol"]["folds_test"], res["protocol"]["folds_train"]
    assert set(tests) == set(trains)
    tested = [n for names in tests.values() for n in names]
    assert sorted(tested) == sorted(r.name for r in load_folder(campaign))  # each once
    sources = {r.name: r.source for r in load_folder(campaign)}
    for fold, names in tests.items():
        assert names and not set(names) & set(trains[fold]), fold
        # a demonstration and its faulty variants stay on one side
        assert not {sources[n] for n in names} & {sources[n] for n in trains[fold]}
    assert res["protocol"]["n_test_samples"] == sum(len(r.t) for r in load_folder(campaign))


def test_evaluate_bundle_leaves_out_its_training_recordings(campaign):
    from monitors.learn.train import TrainConfig, train

    recs = load_folder(campaign)
    cfg = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False)
    bundle = train(recs[:4], recs[4:5], cfg)
    ev = E.evaluate_bundle(bundle, recs, ("learned", "envelope"))
    # the validation recording chose the thresholds: it is seen too
    assert [t.name for t in ev.truths] == [r.name for r in recs[5:]]
    assert set(ev.outputs) == {"learned", "envelope"}
    with pytest.raises(E.DataError, match="training set"):
        E.evaluate_bundle(bundle, recs[:4], ("learned",))


def test_demo_writes_report_and_states_the_sign_once(campaign, tmp_path, capsys):
    from monitors.learn.train import TrainConfig, train
    from twin.cli.demo import demo_evaluate

    recs = load_folder(campaign)
    cfg = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False)
    bundle = train(recs[:4], recs[4:5], cfg)
    demo_evaluate(bundle, recs[5:], tmp_path)
    shown = capsys.readouterr().out
    assert shown.count("+ = the alarm came before the error") == 1
    head = next(line for line in shown.splitlines() if line.startswith("setup"))
    assert head.index("AUC") < head.index("F1")  # the order `twin evaluate` prints
    assert "learned" in shown and "0.86, 0.88, -1693" in shown
    report = (tmp_path / "report.md").read_text()
    assert "roc_curves.png" in report and (tmp_path / "roc_curves.png").stat().st_size > 1000
    for rows in markdown_tables(report):
        assert len({cells(r) for r in rows}) == 1, rows[0]


def _truth(gesture, erroneous, onset=None):
    n = len(gesture)
    t = np.arange(n) * 0.1
    g = np.asarray(gesture, dtype=str)
    e = np.asarray(erroneous, bool)
    o = np.full(n, np.nan) if onset is None else np.asarray(onset, float)
    return E.Truth("x", "f", t, g, e, o, False, g, g, np.zeros(n))


def test_segment_level_detection_counts_each_gesture_once():
    # segments: G1 normal, G2 erroneous, G2 normal, G3 erroneous
    t = _truth(["G1"] * 3 + ["G2"] * 4 + ["G3"] * 3, [0, 0, 0, 1, 1, 0, 0, 1, 1, 1])
    alarm = np.array([0, 0, 0, 0, 1, 0, 1, 0, 0, 0], bool)
    c = E._segment_confusion(t, alarm)
    assert (c.tp, c.fn, c.fp, c.tn) == (1, 1, 1, 1)
    # the per-sample view of the same case: 1 of 5 erroneous samples flagged
    from monitors.evaluation.metrics import confusion

    assert confusion(t.erroneous, alarm).tpr == pytest.approx(0.2)


def test_identity_baseline_uses_training_anomaly_rates():
    rates = E.anomaly_rates([_rec(["G1", "G1", "G2", "G2"], [0, 0, 1, 0])])
    assert rates == {"G1": 0.0, "G2": 0.5}
    assert E._identity(np.array(["G2", "G1", "G9"]), rates).tolist() == [0.5, 0.0, 0.0]


def _rec(gesture, erroneous):
    from monitors.learn.recording import Recording
    from twin.types import Kinematics

    n = len(gesture)
    kin = Kinematics(np.arange(n) / 30.0, {"left": np.zeros((n, 19))})
    g = np.asarray(gesture, str)
    return Recording("r", kin, None, g, np.asarray(erroneous, bool), np.full(n, np.nan))


def test_aggregate_gives_mean_and_std_over_seeds():
    def one(auc, acc):
        setups = {"hybrid": {"auc": auc, "f1": 0.5, "per_gesture_auc": {"G1": auc}}}
        gesture = {"accuracy": acc, "raw": {"accuracy": acc - 0.1}}
        return {"setups": setups, "gesture": gesture, "baselines": {"identity_auc": 0.7},
                "sizes": {}, "folds": []}  # fmt: skip

    res = E.aggregate({1: one(0.8, 0.9), 2: one(0.9, 0.7)}, {"split": "kfold"})
    h = res["setups"]["hybrid"]
    assert h["auc"] == pytest.approx(0.85) and h["auc_std"] == pytest.approx(
        np.std([0.8, 0.9], ddof=1)
    )
    assert h["f1_std"] == 0.0 and h["per_gesture_auc"]["G1"] == pytest.approx(0.85)
    assert res["gesture"]["accuracy"] == pytest.approx(0.8)
    assert res["gesture"]["raw"]["accuracy"] == pytest.approx(0.7)
    assert set(res["seeds"]) == {"1", "2"}
    assert to_jsonable({"a": float("nan"), "b": np.float32(1.5)}) == {"a": None, "b": 1.5}


def test_decimate_keeps_labels_and_rate(campaign):
    rec = load_folder(campaign)[4]
    d = E.decimate(rec, 2)
    assert len(d.t) == (len(rec.t) + 1) // 2 and d.rate_hz == pytest.approx(rec.rate_hz / 2)
    assert np.array_equal(d.erroneous, rec.erroneous[::2])
    assert np.array_equal(d.gesture, rec.gesture[::2]) and d.faulty == rec.faulty
    same = E.load_recordings(campaign, decimate_by=2)[4]
    assert same.name == rec.name and np.allclose(same.kin.arms["left"], d.kin.arms["left"])


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--setups", "hybrid,magic"], "--setups: unknown"),
        (["--seeds", "1,x"], "--seeds takes integers"),
        (["--folds", "1"], "--folds must be >= 2"),
        (["--context-option", "dropout"], "KEY=VALUE"),
    ],
)
def test_bad_flags_exit_2(tmp_path, capsys, extra, message):
    argv = ["evaluate", str(tmp_path), "--out", str(tmp_path / "r"), "--quiet", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_data_and_bad_model_folder_exit_2(tmp_path, campaign, capsys):
    assert main(["evaluate", str(tmp_path / "nope"), "--out", str(tmp_path / "r")]) == 2
    assert "not a folder" in capsys.readouterr().err
    argv = ["evaluate", str(campaign), "--models", str(tmp_path), "--out", str(tmp_path / "r"),
            "--quiet"]  # fmt: skip
    assert main(argv) == 2
    assert "not a model folder" in capsys.readouterr().err


def test_results_json_is_strict_json(evaluated):
    """Undefined numbers (e.g. an AUC without both classes) are null, never NaN/Infinity."""
    out, _ = evaluated

    def refuse(name):
        raise AssertionError(f"results.json holds {name}")

    json.loads((out / "results.json").read_text(), parse_constant=refuse)


def _strip_timings(x):
    """A summary without its timing fields (they differ run to run)."""
    if isinstance(x, dict):
        return {
            k: _strip_timings(v)
            for k, v in x.items()
            if k not in ("train_s", "timings", "compute_ms_per_sample")
        }
    if isinstance(x, list):
        return [_strip_timings(v) for v in x]
    return x


def test_faulty_runs_kept_at_ticks_give_the_same_evaluation(campaign):
    """Issue 16's storage: faulty runs held at their model ticks between training and test
    (read whole again when evaluated) give the results of holding them whole."""
    whole = E.load_recordings(campaign)
    held = E.load_recordings(campaign, ticks_hz=20.0)
    faulty = [r for r in held if r.faulty]
    assert faulty and all(r.ticks_only and len(r.t) * 4 < len(w.t) for r, w in
                          zip(faulty, [w for w in whole if w.faulty], strict=True))  # fmt: skip
    assert not any(r.ticks_only for r in held if not r.faulty)
    for r, w in zip(held, whole, strict=True):
        assert r.label_sizes() == E.gesture_sizes([w])
        back = E.full_recording(r)
        assert np.array_equal(back.t, w.t) and np.array_equal(
            back.kin.arms["left"], w.kin.arms["left"]
        )
        assert np.array_equal(back.unsafe, w.unsafe) and (back.gesture == w.gesture).all()
    assert E.anomaly_rates(held) == E.anomaly_rates(whole)
    cfg = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False)
    runs = [E.summarize(E.run_protocol(r, "kfold", cfg, k=2)) for r in (whole, held)]
    assert to_jsonable(_strip_timings(runs[0])) == to_jsonable(_strip_timings(runs[1]))


def test_protocol_as_tasks_in_chunks_equals_the_local_loop(campaign):
    """run_protocols' two maps (trainings, then held-out chunks of one recording each) merge
    into the Evaluation of the local per-fold loop."""
    from monitors.evaluation.evaluate_tasks import run_protocols

    recs = E.load_recordings(campaign, ticks_hz=20.0)
    cfg = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False)
    local = E.run_protocol(recs, "kfold", cfg, k=2)
    tasks = run_protocols(recs, "kfold", cfg, [0], k=2, chunk=1)[0]
    assert [t.name for t in tasks.truths] == [t.name for t in local.truths]
    assert [f.name for f in tasks.folds] == [f.name for f in local.folds]
    assert to_jsonable(_strip_timings(E.summarize(tasks))) == to_jsonable(
        _strip_timings(E.summarize(local))
    )
