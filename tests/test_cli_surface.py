"""One surface: every option `twin train --help` and `twin evaluate --help` show changes what
the default pipeline does, each command shows at most 20 options, the research knobs are
hidden (listed by --help-all), one name means one thing, and `train()` of the Python API with
no config gives the model `twin train` gives on the same data.

How an option is checked: an option that shapes training is trained with (the defaults, and
one alternative value from TRAINING) on a tiny simulated campaign, and the two model folders
must differ; `twin evaluate`'s training options must reach the protocol it runs (the same
config fields train() resolves); options that act on output or execution have their effect
checked in OUTPUT. The walk fails on an option in neither table, and the check itself fails on
an inert option (the self-checks at the end).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from monitors import load_recordings, train
from monitors.alarms.fusion import SETUPS
from monitors.evaluation import evaluate as E
from monitors.learn.model_folder import load_bundle, save_bundle
from monitors.learn.splits import validation_split
from twin.cli import build_parser, main
from twin.cli.args import apply_common
from twin.cluster import parse_cluster
from twin.progress import plain_mode, set_plain

# Given to both runs of every training comparison (it is not the option under test): one
# gesture-classifier epoch keeps each training to seconds.
FAST = ["--context-epochs", "1"]
# The alternative of each option that shapes training (option -> the flags of the other run).
# --labels acts on JIGSAWS task folders, so it is trained on one (LABELLED).
TRAINING: dict[str, list[str]] = {
    "--split": ["--split", "loso"],
    "--preset": ["--preset", "none"],
    "--classifier": ["--classifier", "lstm"],
    "--prior": ["--prior", "markov"],
    "--refit-context": ["--refit-context"],  # raven-1khz: off
    "--fa-per-min": ["--fa-per-min", "20"],
    "--seed": ["--seed", "1"],
    "--setup": ["--setup", "non-context"],
}
LABELLED = "--labels"
# Options that act on output or execution: what each does (checked by the test named).
OUTPUT: dict[str, dict[str, str]] = {
    "train": {
        "--out": "the model folder is written there (test_train_out_json_and_onnx)",
        "--json": "the summary as JSON at PATH (test_train_out_json_and_onnx)",
        "--onnx": "ONNX files beside the weights (test_train_out_json_and_onnx)",
        "--quiet": "plain progress lines on a terminal (test_quiet_means_plain_lines)",
    },
    "evaluate": {
        "--out": "report.md, results.json, plots there (test_evaluate_out_and_json)",
        "--json": "a copy of results.json at PATH (test_evaluate_out_and_json)",
        "--quiet": "plain progress lines on a terminal (test_quiet_means_plain_lines)",
        "--seeds": "one protocol per seed (test_evaluate_execution_options)",
        "--folds": "the k of the k-fold split (test_evaluate_execution_options)",
        "--max-folds": "only the first N folds (test_evaluate_execution_options)",
        "--setups": "the setups evaluated (test_evaluate_execution_options)",
        "--test": "separate test sets (test_evaluate_execution_options)",
        "--cluster": "the fold trainings as Dask tasks (test_evaluate_execution_options)",
        "--models": "a fixed model folder, no training (test_evaluate_models_and_fallback)",
        "--fallback": "envelope rules for a missing model (test_evaluate_models_and_fallback)",
    },
}
MAX_OPTIONS = 20


# ---------------------------------------------------------------- data and runs


@pytest.fixture(scope="module")
def data(small_campaign) -> Path:
    """A tiny campaign: 4 fault-free Raven II demos (2 subjects x 2 trials, 100 Hz, 12 s) and
    a grasper fault injected into each: the raven-1khz preset's kind of data."""
    return small_campaign[0]


@pytest.fixture(scope="module")
def jigsaws(tmp_path_factory) -> tuple[Path, Path]:
    """A JIGSAWS-shaped task folder (30 Hz kinematics, 4 trials) and, outside it, consensus
    error labels marking G2 of two trials erroneous."""
    root = tmp_path_factory.mktemp("surface_jig") / "Needle_Passing"
    (root / "kinematics" / "AllGestures").mkdir(parents=True)
    (root / "transcriptions").mkdir()
    rng = np.random.default_rng(0)
    for code in ("B001", "B002", "C001", "C002"):
        rows = rng.normal(size=(90, 76))
        text = "".join(" ".join(f"{v:.6f}" for v in r) + "\n" for r in rows)
        (root / "kinematics" / "AllGestures" / f"Needle_Passing_{code}.txt").write_text(text)
        (root / "transcriptions" / f"Needle_Passing_{code}.txt").write_text(
            "1 30 G1\n31 60 G2\n61 90 G3\n"
        )
    labels = root.parent / "labels"
    labels.mkdir()
    rows = [f"Needle_Passing_{c}_31_60.avi,{int(c in ('B001', 'C001'))}" for c in
            ("B001", "B002", "C001", "C002")]  # fmt: skip
    (labels / "error_NP_G2.csv").write_text("name,label_err1_nor0\n" + "\n".join(rows) + "\n")
    return root, labels


def _train(data: Path, out: Path, *flags: str) -> Path:
    argv = ["train", str(data), "--out", str(out), "--quiet", *flags]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0, argv
    return out


TIMINGS = {"time_s", "timings"}


def _no_timings(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _no_timings(v) for k, v in x.items() if k not in TIMINGS}
    if isinstance(x, list):
        return [_no_timings(v) for v in x]
    return x


def model_state(folder: Path) -> dict[str, Any]:
    """What a model folder holds, for comparing trainings: monitor.json without its info
    (timings, names, the training config), the other JSON files without timings, the weights
    as bytes."""
    state: dict[str, Any] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix == ".json":
            doc = json.loads(path.read_text())
            if path.name == "monitor.json":
                doc.pop("info")
            state[path.name] = _no_timings(doc)
        else:
            state[path.name] = path.read_bytes()
    return state


def changes(default: Path, other: Path) -> bool:
    """Whether two trainings made different models."""
    return model_state(default) != model_state(other)


@pytest.fixture(scope="module")
def default_model(data, tmp_path_factory) -> Path:
    """`twin train DATA` with the defaults (and FAST, which every comparison shares)."""
    return _train(data, tmp_path_factory.mktemp("m") / "default", *FAST)


# ---------------------------------------------------------------- the walk


def _visible(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options --help shows (not -h/--help-all, not hidden advanced ones, no positionals)."""
    return [
        a for a in parser._actions
        if a.option_strings and a.help is not argparse.SUPPRESS
        and not isinstance(a, argparse._HelpAction)
    ]  # fmt: skip


def _commands(parser: argparse.ArgumentParser | None = None) -> dict[str, argparse.ArgumentParser]:
    parser = parser or build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def unchecked(command: str, parser: argparse.ArgumentParser) -> set[str]:
    """The visible options of `command` that no table here checks."""
    return {a.option_strings[0] for a in _visible(parser)} - _listed(command)


def _listed(command: str) -> set[str]:
    """The options the tables check for `command` (--setup is twin train's only)."""
    listed = set(OUTPUT[command]) | set(TRAINING) | {LABELLED}
    return listed if command == "train" else listed - {"--setup"}


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_every_visible_option_is_in_a_table(command):
    parser = _commands()[command]
    assert not unchecked(command, parser), f"twin {command}: options no test checks"
    shown = {a.option_strings[0] for a in _visible(parser)}
    assert shown == _listed(command)  # a table entry for an option that is gone fails too


def test_every_command_shows_at_most_20_options():
    for name, parser in _commands().items():
        shown = [a.option_strings[0] for a in _visible(parser)]
        assert len(shown) <= MAX_OPTIONS, f"twin {name}: {len(shown)} options: {shown}"


@pytest.mark.parametrize("option", sorted(TRAINING))
def test_a_training_option_changes_the_trained_model(option, data, default_model, tmp_path):
    other = _train(data, tmp_path / "other", *FAST, *TRAINING[option])
    assert changes(default_model, other), f"twin train {' '.join(TRAINING[option])}: same model"


def test_labels_change_the_model_of_a_jigsaws_folder(jigsaws, tmp_path):
    task, labels = jigsaws
    quick = [*FAST, "--context-members", "1"]  # (both runs: jigsaws-30hz averages three)
    plain = _train(task, tmp_path / "plain", *quick)
    labelled = _train(task, tmp_path / "labelled", *quick, "--labels", "consensus", str(labels))
    assert changes(plain, labelled)
    assert (labelled / "shared_detector.pt").exists()  # error labels: a detector to train
    assert not (plain / "shared_detector.pt").exists()


# ---------------------------------------------------------------- evaluate's protocol


class _Stop(Exception):
    """Raised by a stand-in once it has seen what the command passed it."""


def _protocol(monkeypatch, *argv: str) -> dict[str, Any]:
    """What `twin evaluate ARGV` hands the protocol (run_protocol's arguments), caught
    before anything is trained."""
    seen: dict[str, Any] = {}

    def run_protocol(recs, split, cfg, setups, k, max_folds, progress, tests=None):
        erroneous = [bool(r.erroneous.any()) for r in recs]
        seen.update(split=split, cfg=cfg, setups=tuple(setups), k=k, max_folds=max_folds,
                    tests=sorted(tests or {}), erroneous=erroneous)  # fmt: skip
        raise _Stop

    monkeypatch.setattr(E, "run_protocol", run_protocol)
    with contextlib.redirect_stdout(io.StringIO()), pytest.raises(_Stop):
        main(["evaluate", *argv, "--quiet"])
    return seen


def test_evaluate_training_options_reach_the_protocol(data, jigsaws, monkeypatch, tmp_path):
    """Each of evaluate's training options (their effect on a trained model is checked above
    on `twin train`) reaches what the folds train with."""
    out = str(tmp_path / "r")
    default = _protocol(monkeypatch, str(data), "--out", out)
    for option, flags in TRAINING.items():
        if option == "--setup":
            continue  # (twin train only)
        other = _protocol(monkeypatch, str(data), "--out", out, *flags)
        assert other != default, f"twin evaluate {' '.join(flags)}: same protocol"
    task, labels = jigsaws
    plain = _protocol(monkeypatch, str(task), "--out", out)
    labelled = _protocol(monkeypatch, str(task), "--out", out, "--labels", "consensus", str(labels))
    assert not any(plain["erroneous"]) and any(labelled["erroneous"])


def test_evaluate_execution_options(data, monkeypatch, tmp_path):
    out = str(tmp_path / "r")
    default = _protocol(monkeypatch, str(data), "--out", out)
    assert (default["cfg"].seed, default["k"], default["max_folds"]) == (0, 5, None)
    assert default["setups"] == SETUPS and default["tests"] == []
    assert _protocol(monkeypatch, str(data), "--out", out, "--seeds", "3,4")["cfg"].seed == 3
    assert _protocol(monkeypatch, str(data), "--out", out, "--folds", "3")["k"] == 3
    assert _protocol(monkeypatch, str(data), "--out", out, "--max-folds", "1")["max_folds"] == 1
    chosen = _protocol(monkeypatch, str(data), "--out", out, "--setups", "hybrid")
    assert chosen["setups"] == ("hybrid",)
    extra = _protocol(monkeypatch, str(data), "--out", out, "--test", str(data / "demos"))
    assert extra["tests"] == ["demos"]
    # --cluster: the cluster it names is opened and the fold trainings go to it as tasks
    import twin.cli.learn as learn

    opened: list = []

    @contextlib.contextmanager
    def cluster_from_args(args):
        opened.append(args.cluster)
        yield None if args.cluster is None else "a cluster"

    def run_protocols(recs, split, cfg, seeds, setups, k, max_folds, progress, cluster):
        opened.append(cluster)
        raise _Stop

    real_load = E.load_recordings
    monkeypatch.setattr(learn, "cluster_from_args", cluster_from_args)
    monkeypatch.setattr(learn, "run_protocols", run_protocols)
    monkeypatch.setattr(E, "load_recordings", lambda *a: real_load(*a[:6]))  # (read here)
    with contextlib.redirect_stdout(io.StringIO()), pytest.raises(_Stop):
        main(["evaluate", str(data), "--out", out, "--cluster", "local:2", "--quiet"])
    assert opened == [parse_cluster("local:2"), "a cluster"]


def test_evaluate_models_and_fallback(data, default_model, monkeypatch, tmp_path, capsys):
    seen: list = []

    def evaluate_bundle(bundle, recs, setups, progress):
        seen.append(bundle)
        raise _Stop

    monkeypatch.setattr(E, "evaluate_bundle", evaluate_bundle)
    out = str(tmp_path / "r")
    with pytest.raises(_Stop):
        main(["evaluate", str(data), "--out", out, "--models", str(default_model), "--quiet"])
    assert seen[-1].config == load_bundle(default_model).config  # the folder's model, no training
    missing = str(tmp_path / "missing")
    assert main(["evaluate", str(data), "--out", out, "--models", missing, "--quiet"]) == 2
    with pytest.raises(_Stop):
        main(["evaluate", str(data), "--out", out, "--models", missing, "--fallback", "envelope"])
    assert seen[-1].info["fallback"] == "envelope"
    assert "--fallback envelope" in capsys.readouterr().err


def test_evaluate_out_and_json(data, tmp_path):
    out, copy = tmp_path / "report", tmp_path / "copy.json"
    argv = ["evaluate", str(data), "--out", str(out), "--json", str(copy), "--max-folds", "1",
            "--setups", "hybrid", "--quiet", *FAST]  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    assert (out / "report.md").exists() and (out / "timeline.png").exists()
    assert json.loads(copy.read_text()) == json.loads((out / "results.json").read_text())


def test_train_out_json_and_onnx(data, default_model, monkeypatch, tmp_path):
    """--out, --json and --onnx act on what is written (the trained bundle is the default
    run's, read back: nothing here depends on training again)."""
    assert (default_model / "monitor.json").exists() and not list(default_model.glob("*.onnx"))
    import twin.cli.learn as learn

    monkeypatch.setattr(learn, "train", lambda *a, **k: load_bundle(default_model))
    out, summary = tmp_path / "m", tmp_path / "train.json"
    _train(data, out, "--json", str(summary), "--onnx")
    assert list(out.glob("*.onnx")) and (out / "monitor.json").exists()
    assert json.loads(summary.read_text())["model"] == str(out / "monitor.json")


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("command", ["train", "evaluate", "simulate", "replay"])
def test_quiet_means_plain_lines(command):
    """One meaning of --quiet: progress as plain lines on a terminal (no redrawn bar)."""
    parser = build_parser()
    argv = {"simulate": ["simulate", "--out", "o"], "replay": ["replay", "x.mcap"]}.get(
        command, [command, "d", "--out", "o"]
    )
    try:
        apply_common(parser.parse_args(argv))
        assert not plain_mode(_Terminal())
        apply_common(parser.parse_args([*argv, "--quiet"]))
        assert plain_mode(_Terminal())
    finally:
        set_plain(False)
    for name, sub in _commands(parser).items():  # the same words wherever it exists
        quiet = [a for a in sub._actions if "--quiet" in a.option_strings]
        assert not quiet or "plain line" in quiet[0].help, name


def test_replay_quiet_drops_the_status_line_and_keeps_the_alarm_lines(
    data, default_model, monkeypatch, tmp_path
):
    log = str(data / "runs" / "S1_T1_fault.mcap")
    printed = {}
    for quiet in ([], ["--quiet"]):
        terminal = _Terminal()
        with monkeypatch.context() as m, contextlib.redirect_stdout(io.StringIO()):
            m.setattr(sys, "stderr", terminal)
            out = str(tmp_path / f"replay{len(quiet)}.mcap")
            argv = ["replay", log, "--fast", "--models", str(default_model), "--out", out]
            try:
                assert main([*argv, *quiet]) == 0
            finally:
                set_plain(False)
        printed[bool(quiet)] = terminal.getvalue()
    assert "\r" in printed[False] and "\r" not in printed[True]  # the redrawn status line
    alarms = [line for line in printed[True].splitlines() if " ALARM " in line]
    assert alarms and all(line in printed[False] for line in alarms)


def test_replay_with_models_writes_every_series_the_foxglove_layout_shows(
    data, default_model, tmp_path
):
    """A replay with a model folder writes p_unsafe with every context and the envelope
    margin (the layout's plot), and, read by Foxglove's reader (tests/test_node.py's
    check_layout.mjs, where node is installed), holds everything viz/foxglove_layout.json names."""
    from mcap.reader import make_reader
    from test_node import check_layout

    out = tmp_path / "fox.mcap"
    argv = ["replay", str(data / "runs" / "S1_T1_fault.mcap"), "--fast", "--quiet"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*argv, "--models", str(default_model), "--out", str(out)]) == 0
    series: dict[str, list] = {"/monitor/context": [], "/monitor/envelope": []}
    with out.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(series)):
            series[channel.topic].append(json.loads(message.data))
    assert series["/monitor/context"] and all(
        0.0 <= m["p_unsafe"] <= 1.0 for m in series["/monitor/context"]
    )
    margins = [m["margin"] for m in series["/monitor/envelope"]]
    assert len(margins) > 100 and all(np.isfinite(margins)) and max(margins) <= 1.0
    got = check_layout(out)
    assert got is None or got[str(out)]["missing"] == [], got


# ---------------------------------------------------------------- one surface, one name


def test_help_hides_the_advanced_options_and_help_all_lists_them(capsys):
    advanced = ["--window", "--groups", "--detector-epochs", "--detector", "--threshold-mode",
                "--target-mode", "--context-option", "--detector-option", "--prior-option",
                "--decimate", "--threads", "--size", "--model-rate", "--context-members",
                "--context-epochs", "--min-alarm-s", "--off-ratio"]  # fmt: skip
    for command in ("train", "evaluate"):
        assert main([command, "--help"]) == 0
        shown = capsys.readouterr().out
        assert main([command, "--help-all"]) == 0
        full = capsys.readouterr().out
        for option in advanced:
            assert f"{option} " not in shown and f"{option} " in full, (command, option)
        assert "advanced options" in full and "--help-all" in shown
        assert main([command, "--help"]) == 0  # (--help-all left the parser as it was)
        assert "--window" not in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "d", "--out", "o", "--no-prior"], "unrecognized arguments: --no-prior"),
        (["monitor", "--source", "replay:x.mcap", "--rate-scale", "2"], "--rate-scale"),
        (["monitor", "--source", "ros2", "--quiet"], "unrecognized arguments: --quiet"),
        (["bench", "--quiet"], "unrecognized arguments: --quiet"),
        (["monitor", "--source", "replay:x.mcap", "--speed", "0"], "--speed must be in"),
        (["replay", "x.mcap", "--speed", "500"], "--speed must be in"),
    ],
)
def test_old_names_and_bad_speeds_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_no_prior_is_prior_none():
    args = build_parser().parse_args(["train", "d", "--out", "o", "--prior", "none"])
    from twin.cli.learn_args import train_config

    cfg = train_config(args)
    assert (cfg.prior, cfg.use_prior) == ("none", False)


def test_prior_none_is_one_setting_in_the_python_api_too(data, tmp_path):
    """TrainConfig(prior="none") makes the model `--prior none` makes: no prior, use_prior
    off in monitor.json (not two settings that disagree)."""
    from monitors.learn.train import TrainConfig

    recs = load_recordings(data)
    fit, val = validation_split(recs, "kfold")
    bundle = train(fit, val, TrainConfig(prior="none", context_epochs=1, progress=False))
    assert bundle.prior is None and bundle.config.use_prior is False


def test_fa_per_min_is_refused_where_the_alarms_have_no_budget(jigsaws, tmp_path, capsys):
    """jigsaws-30hz's alarms are per-tick F1 thresholds (JIGSAWS has no fault-free trials):
    a budget there would change nothing, so it is refused in one line."""
    task, _ = jigsaws
    for command, out in (("train", "m"), ("evaluate", "r")):
        argv = [command, str(task), "--out", str(tmp_path / out), "--fa-per-min", "1"]
        assert main(argv) == 2
        assert "per-tick f1 thresholds, not a false-alarm budget" in capsys.readouterr().err


def test_the_preset_trained_is_the_one_printed(data, tmp_path, capsys):
    """The CLI chooses the preset from the data as it reads it; train() trains that one,
    also when --decimate brings the rate under the 30 Hz preset's threshold."""
    out = tmp_path / "decimated"
    argv = ["train", str(data), "--out", str(out), *FAST, "--decimate", "2"]
    assert main(argv) == 0
    assert "preset: raven-1khz" in capsys.readouterr().out
    info = json.loads((out / "monitor.json").read_text())["info"]
    assert info["preset"] == info["train_config"]["preset"] == "raven-1khz"


def test_monitor_and_replay_speed_are_one_option():
    commands = _commands()
    helps = {
        name: next(a for a in commands[name]._actions if "--speed" in a.option_strings)
        for name in ("monitor", "replay", "view")
    }
    assert all("times real time" in a.help and a.default == 1.0 for a in helps.values())


def test_labels_on_mcap_logs_are_refused(data, tmp_path, capsys):
    argv = ["train", str(data), "--out", str(tmp_path / "m"), "--labels", "consensus"]
    assert main(argv) == 2
    assert "only for a JIGSAWS task folder" in capsys.readouterr().err


def test_monitor_refuses_a_setup_that_needs_the_true_gesture(
    default_model, monkeypatch, tmp_path, capsys
):
    import twin.cli.monitor as live

    def no_network(*args):
        raise AssertionError("connected before refusing")

    monkeypatch.setattr(live, "participant", no_network)
    argv = ["monitor", "--source", "ros2", "--setup", "perfect-boundaries"]
    assert main([*argv, "--models", str(default_model)]) == 2
    err = capsys.readouterr().err
    assert "true gesture" in err and len(err.strip().splitlines()) == 1
    # a model whose own default setup needs it is refused the same way
    folder = tmp_path / "pb"
    shutil.copytree(default_model, folder)
    doc = json.loads((folder / "monitor.json").read_text())
    doc["config"]["setup"] = "perfect-boundaries"
    (folder / "monitor.json").write_text(json.dumps(doc))
    assert main(["monitor", "--source", "ros2", "--models", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "true gesture" in err and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------- the Python API


def test_train_with_no_config_is_twin_train(data, tmp_path):
    """`train(fit, val)` (no config) on the data and split `twin train DATA` uses gives the
    same model; training runs on the preset's one torch thread and restores the caller's."""
    cli = _train(data, tmp_path / "cli")
    recs = load_recordings(data)
    fit, val = validation_split(recs, "kfold")
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        bundle = train(fit, val)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    save_bundle(bundle, tmp_path / "api")
    assert model_state(tmp_path / "api") == model_state(cli)
    info = json.loads((cli / "monitor.json").read_text())["info"]
    assert bundle.info["preset"] == info["preset"] == "raven-1khz"
    assert bundle.info["train_config"] == info["train_config"]


# ---------------------------------------------------------------- the checks can fail


def test_an_inert_option_is_caught(data, default_model, tmp_path):
    """--window shapes only the library detectors: with the default shared detector it
    changes nothing, and the comparison above says so (it would fail such an option)."""
    same = _train(data, tmp_path / "window", *FAST, "--window", "3")
    assert not changes(default_model, same)


def test_a_new_visible_option_fails_the_walk():
    parser = _commands()["train"]
    extra = argparse.ArgumentParser(parents=[parser], add_help=False, conflict_handler="resolve")
    extra.add_argument("--shiny", action="store_true", help="a new knob")
    assert unchecked("train", extra) == {"--shiny"}
    hidden = argparse.ArgumentParser(parents=[parser], add_help=False, conflict_handler="resolve")
    hidden.add_argument("--hidden", help=argparse.SUPPRESS)
    assert unchecked("train", hidden) == set()
