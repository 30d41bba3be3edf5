"""Presets (monitors/learn/presets.py, twin/cli/presets.py): chosen from the data's rate and kind,
named with --preset, and overridden by any flag given explicitly."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from conftest import sim_demo

from monitors.context.classifier import LSTMGestureClassifier
from monitors.learn.presets import DataKind, choose, detect
from monitors.learn.train import _one_classifier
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
    args = build_parser().parse_args(["train", *argv, "--out", "unused"])
    shown = io.StringIO()
    apply_preset(args, out=shown, keep_rate=keep_rate)
    return args, shown.getvalue().strip()


def test_detect_reads_the_rate_and_kind_of_the_data(joint_logs, kinematics_task):
    assert detect(joint_logs) == DataKind(1000.0, True)
    assert detect(kinematics_task) == DataKind(30.0, False)
    assert choose(DataKind(30.0, False)).name == "jigsaws-30hz"
    assert choose(DataKind(1000.0, True)).values["decimate"] == 1  # native rate (issue 16)
    assert choose(DataKind(100.0, True)).name == "raven-1khz"


def test_jigsaws_preset_from_30_hz_kinematics(kinematics_task):
    args, shown = _resolve(str(kinematics_task))
    assert shown == "preset: jigsaws-30hz (from the data: 30 Hz kinematics)"
    cfg = train_config(args)
    assert (cfg.size, cfg.model_rate_hz, cfg.context_epochs) == ("full", 10.0, 12)
    assert (cfg.context_members, cfg.refit_context) == (3, True)  # issue 14
    assert cfg.extra["context"]["channels"] == 96 and cfg.extra["context"]["layers"] == 6
    assert cfg.extra["context"]["val_fraction"] == 0.0  # no trial held out for early stopping
    assert cfg.extra["context"]["phase_weight"] == 5.0  # the gesture-progress regression
    assert not cfg.extra.get("prior")  # the prior's own defaults (monitors.context.priors.DEFAULTS)
    assert args.threads == 1


def test_jigsaws_preset_leaves_its_tcn_options_out_of_an_lstm(kinematics_task):
    # the method's LSTM baseline on JIGSAWS: it takes none of the TCN's options (channels...)
    args, _ = _resolve(
        str(kinematics_task), "--classifier", "lstm", "--context-option", "dropout=0.3"
    )
    cfg = train_config(args)
    assert cfg.extra["context"] == {"dropout": 0.3} and cfg.context_members == 3
    model = _one_classifier(cfg, seed=0)
    assert isinstance(model, LSTMGestureClassifier) and model.dropout == 0.3


def test_raven_preset_from_1_khz_joint_logs(joint_logs):
    args, shown = _resolve(str(joint_logs))
    assert shown == "preset: raven-1khz (from the data: 1000 Hz joint logs)"
    cfg = train_config(args)
    assert (args.decimate, cfg.size, cfg.context_epochs, cfg.detector_epochs) == (
        1, "small", 10, 5,
    )  # fmt: skip
    assert (cfg.context_members, cfg.refit_context) == (1, False)  # the paper grid's budget
    model = _one_classifier(cfg, seed=0)  # size small's 8 layers, 64 channels, JIGSAWS' aids
    assert (model.channels, model.layers, model.chunk) == (64, 8, 0)  # whole recordings
    assert (model.smooth_weight, model.phase_weight) == (0.15, 5.0)
    assert (model.noise_std, model.time_warp) == (0.05, 0.1)
    args, _ = _resolve(str(joint_logs), keep_rate=True)  # twin train: models fit 1 kHz logs
    assert (args.decimate, args.size) == (1, "small")
    args, _ = _resolve(str(joint_logs), "--decimate", "5", keep_rate=True)
    assert args.decimate == 5


def test_explicit_flags_win_over_the_preset(kinematics_task):
    args, _ = _resolve(
        str(kinematics_task), "--size", "tiny", "--context-epochs", "3",
        "--context-option", "channels=16", "--threads", "2",
    )  # fmt: skip
    cfg = train_config(args)
    assert (cfg.size, cfg.context_epochs, cfg.model_rate_hz, args.threads) == ("tiny", 3, 10.0, 2)
    assert cfg.extra["context"]["channels"] == 16  # the user's value
    assert cfg.extra["context"]["layers"] == 6  # the preset's, not overridden


def test_named_preset_and_none(joint_logs):
    args, shown = _resolve(str(joint_logs), "--preset", "jigsaws-30hz")
    assert shown == "preset: jigsaws-30hz (named by --preset)"
    assert train_config(args).model_rate_hz == 10.0
    args, _ = _resolve(str(joint_logs), "--preset", "none")
    cfg = train_config(args)
    assert (cfg.size, cfg.context_epochs, cfg.detector_epochs, args.decimate) == ("full", 60, 15, 1)
    assert (cfg.context_members, cfg.refit_context) == (1, True)
    args, _ = _resolve(str(joint_logs), "--context-members", "2", "--refit-context")
    assert (train_config(args).context_members, train_config(args).refit_context) == (2, True)
