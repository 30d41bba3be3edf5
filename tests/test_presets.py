"""Presets (monitors/learn/presets.py, twin/cli/presets.py): chosen from the data's rate and kind,
named with --preset, resolved in train() (`resolve`) and overridden by any flag given
explicitly."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from conftest import sim_demo

from monitors.context.classifier import LSTMGestureClassifier
from monitors.learn.presets import BASE, PRESETS, DataKind, choose, detect, resolve
from monitors.learn.train import TrainConfig, TrainError, _one_classifier, resolve_config
from twin.cli import build_parser
from twin.cli.learn_args import train_config
from twin.cli.presets import apply_preset
from twin.logs import write_trajectory


@pytest.fixture(scope="module")
def joint_logs(tmp_path_factory) -> Path:
    """A campaign-shaped folder with one simulated 1 kHz Raven II joint log."""
    d = tmp_path_factory.mktemp("raven")
    (d / "demos").mkdir()
    write_trajectory(d / "demos" / "S1_T1.mcap", sim_demo(1, 1, rate=1000.0))
    return d


@pytest.fixture
def kinematics_task(tmp_path: Path) -> Path:
    """A JIGSAWS-shaped task folder: 30 Hz kinematics (76 columns) and a transcription."""
    root = tmp_path / "Needle_Passing"
    (root / "kinematics" / "AllGestures").mkdir(parents=True)
    (root / "transcriptions").mkdir()
    rows = np.random.default_rng(0).normal(size=(60, 76))
    text = "".join(" ".join(f"{v:.6f}" for v in r) + "\n" for r in rows)
    (root / "kinematics" / "AllGestures" / "Needle_Passing_B001.txt").write_text(text)
    (root / "transcriptions" / "Needle_Passing_B001.txt").write_text("1 30 G1\n31 60 G2\n")
    return root


def _resolve(*argv: str, keep_rate: bool = False):
    """(args, the printed preset line, the TrainConfig train() resolves the flags to)."""
    args = build_parser().parse_args(["train", *argv, "--out", "unused"])
    shown = io.StringIO()
    preset = apply_preset(args, out=shown, keep_rate=keep_rate)
    return args, shown.getvalue().strip(), resolve(train_config(args), preset)


def test_detect_reads_the_rate_and_kind_of_the_data(joint_logs, kinematics_task):
    assert detect(joint_logs) == DataKind(1000.0, True)
    assert detect(kinematics_task) == DataKind(30.0, False)
    assert choose(DataKind(30.0, False)).name == "jigsaws-30hz"
    assert choose(DataKind(1000.0, True)).values["decimate"] == 1  # native rate (issue 16)
    assert choose(DataKind(100.0, True)).name == "raven-1khz"


def test_jigsaws_preset_from_30_hz_kinematics(kinematics_task):
    args, shown, cfg = _resolve(str(kinematics_task))
    assert shown == "preset: jigsaws-30hz (from the data: 30 Hz kinematics)"
    assert (cfg.size, cfg.model_rate_hz, cfg.context_epochs) == ("full", 10.0, 12)
    assert (cfg.context_members, cfg.refit_context) == (3, True)  # issue 14
    assert cfg.extra["context"]["channels"] == 96 and cfg.extra["context"]["layers"] == 6
    assert cfg.extra["context"]["val_fraction"] == 0.0  # no trial held out for early stopping
    assert cfg.extra["context"]["phase_weight"] == 5.0  # the gesture-progress regression
    assert not cfg.extra.get("prior")  # the prior's own defaults (monitors.context.priors.DEFAULTS)
    assert cfg.threads == 1  # (and the command runs on it: apply_preset sets torch)


def test_jigsaws_preset_leaves_its_tcn_options_out_of_an_lstm(kinematics_task):
    # the method's LSTM baseline on JIGSAWS: it takes none of the TCN's options (channels...)
    _, _, cfg = _resolve(
        str(kinematics_task), "--classifier", "lstm", "--context-option", "dropout=0.3"
    )
    assert cfg.extra["context"] == {"dropout": 0.3} and cfg.context_members == 3
    model = _one_classifier(cfg, seed=0)
    assert isinstance(model, LSTMGestureClassifier) and model.dropout == 0.3


def test_raven_preset_from_1_khz_joint_logs(joint_logs):
    args, shown, cfg = _resolve(str(joint_logs))
    assert shown == "preset: raven-1khz (from the data: 1000 Hz joint logs)"
    assert (args.decimate, cfg.size, cfg.context_epochs, cfg.detector_epochs) == (
        1, "small", 10, 5,
    )  # fmt: skip
    assert (cfg.context_members, cfg.refit_context) == (1, False)  # the paper grid's budget
    model = _one_classifier(cfg, seed=0)  # size small's 8 layers, 64 channels, JIGSAWS' aids
    assert (model.channels, model.layers, model.chunk) == (64, 8, 0)  # whole recordings
    assert (model.smooth_weight, model.phase_weight) == (0.15, 5.0)
    assert (model.noise_std, model.time_warp) == (0.05, 0.1)
    args, _, cfg = _resolve(str(joint_logs), keep_rate=True)  # twin train: models fit 1 kHz logs
    assert (args.decimate, cfg.size) == (1, "small")
    args, _, _ = _resolve(str(joint_logs), "--decimate", "5", keep_rate=True)
    assert args.decimate == 5


def test_explicit_flags_win_over_the_preset(kinematics_task):
    args, _, cfg = _resolve(
        str(kinematics_task), "--context-epochs", "3", "--context-option", "channels=16",
        "--threads", "2",
    )  # fmt: skip
    assert (cfg.size, cfg.context_epochs, cfg.model_rate_hz, cfg.threads) == ("full", 3, 10.0, 2)
    assert args.threads == 2
    assert cfg.extra["context"]["channels"] == 16  # the user's value
    assert cfg.extra["context"]["layers"] == 6  # the preset's, not overridden


def test_another_size_leaves_out_the_presets_architecture(kinematics_task):
    # the preset's channels and layers refine its own size (full); a config of another size
    # gets that size's models, with the preset's training options and the user's own
    _, _, cfg = _resolve(str(kinematics_task), "--size", "tiny", "--context-option", "layers=3")
    assert cfg.size == "tiny" and "channels" not in cfg.extra["context"]
    assert cfg.extra["context"]["layers"] == 3  # the user's
    assert cfg.extra["context"]["dropout"] == 0.5 and cfg.extra["context"]["chunk"] == 150
    model = _one_classifier(cfg, seed=0)
    assert (model.channels, model.layers) == (8, 3)  # size tiny's channels, the user's layers


def test_named_preset_and_none(joint_logs):
    args, shown, cfg = _resolve(str(joint_logs), "--preset", "jigsaws-30hz")
    assert shown == "preset: jigsaws-30hz (named by --preset)"
    assert cfg.model_rate_hz == 10.0 and cfg.preset == "jigsaws-30hz"
    args, _, cfg = _resolve(str(joint_logs), "--preset", "none")
    assert (cfg.size, cfg.context_epochs, cfg.detector_epochs, args.decimate) == ("full", 60, 15, 1)
    assert (cfg.context_members, cfg.refit_context) == (1, True)
    _, _, cfg = _resolve(str(joint_logs), "--context-members", "2", "--refit-context")
    assert (cfg.context_members, cfg.refit_context) == (2, True)


def test_the_flags_pass_only_what_was_given(joint_logs):
    # train() resolves the rest: a flag left out is None ("the preset's") in the TrainConfig
    args = build_parser().parse_args(["train", str(joint_logs), "--out", "unused"])
    cfg = train_config(args)
    assert all(getattr(cfg, k) is None for k in BASE) and cfg.preset is None
    assert cfg.extra == {"context": {}, "detectors": {}, "prior": {}}


def test_train_config_resolves_from_the_recordings():
    """The Python API: TrainConfig() takes the preset of its recordings, as `twin train`
    does, and every setting it gives wins; resolving twice changes nothing."""
    from monitors.learn.recording import from_trajectory

    recs = [from_trajectory(sim_demo(1, 1, rate=200.0), "a")]
    cfg = resolve_config(recs)
    raven = PRESETS["raven-1khz"]
    assert cfg.preset == "raven-1khz" and cfg.size == "small" and cfg.threads == 1
    assert (cfg.context_epochs, cfg.detector_epochs, cfg.refit_context) == (10, 5, False)
    assert cfg.extra["context"] == raven.options["context"]
    assert resolve(cfg, raven) == cfg
    mine = resolve_config(recs, TrainConfig(context_epochs=2, refit_context=True, preset=None))
    assert (mine.context_epochs, mine.refit_context, mine.size) == (2, True, "small")
    none = resolve_config(recs, TrainConfig(preset="none"))
    assert {k: getattr(none, k) for k in BASE} == BASE and none.extra == {}
    with pytest.raises(TrainError, match="unknown preset 'fast'"):
        resolve_config(recs, TrainConfig(preset="fast"))
