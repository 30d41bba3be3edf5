"""Presets: the best measured training settings per input kind, chosen from the data.

Two kinds of data reach `twin train` and `twin evaluate`: ~30 Hz tool kinematics
(JIGSAWS-like, e.g. a JIGSAWS task folder) and ~1 kHz joint logs (Raven-like, e.g. a
simulated campaign). Each preset holds the settings docs/results.md measured best for its
kind (docs/context.md for the gesture classifier), so the documented commands need no flags.
`monitors.learn.train.train` chooses the preset from its recordings (`recordings_kind` +
`choose`) and `resolve` fills every setting its TrainConfig leaves None from it, so the Python
API and the command line train the same model; `detect(path)` names the same preset from a
folder before it is read (the CLI prints it, and the evaluation's tick storage needs it).
Settings given explicitly (TrainConfig fields, CLI flags) override a preset's values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from robots.errors import InputError

if TYPE_CHECKING:
    from monitors.learn.recording import Recording

LOW_RATE_HZ = 60.0  # below: kinematics-like (JIGSAWS 30 Hz); at or above: joint-log-like

# The built-in value of every TrainConfig setting a preset may set: what `--preset none`
# gives, and what a preset leaves alone. model_rate_hz None: the input rate up to 30 Hz, else
# 20 Hz (monitors.learn.train.model_rate); threads None: torch's own choice.
BASE: dict[str, Any] = {
    "size": "full",
    "model_rate_hz": None,
    "context_epochs": 60,
    "detector_epochs": 15,
    "threshold_mode": "policy",
    "refit_context": True,
    "context_members": 1,
    "threads": None,
}
# A part's options that are its architecture, which `size` otherwise sets: a preset's values
# of these refine the preset's own size only, so a config that names another size gets that
# size's models (e.g. size "tiny" in tests: 8 channels, not the raven preset's 64).
ARCHITECTURE = {"context": ("channels", "layers")}


@dataclass(frozen=True)
class Preset:
    """Named settings: TrainConfig fields (and the CLI's `decimate`) -> values, and options
    per trained part ("context", "detectors", "prior")."""

    name: str
    description: str
    values: dict[str, Any] = field(default_factory=dict)
    options: dict[str, dict[str, Any]] = field(default_factory=dict)  # context/detector/prior


# docs/context.md's best TCN on JIGSAWS: 6 layers at 10 Hz, three of 96 channels averaged.
JIGSAWS_30HZ = Preset(
    "jigsaws-30hz",
    "~30 Hz tool kinematics (JIGSAWS): 3 x TCN 96x6 at 10 Hz, 12 context epochs",
    values={
        "size": "full",
        "model_rate_hz": 10.0,
        "context_epochs": 12,
        # three classifiers of 96 channels averaged: +1.5 points on Needle_Passing LOSO over
        # one of 128 (docs/notes.md); a context tick 142-152 us median (docs/context.md "Cost
        # of a context tick"; three of 128 would cost about twice that)
        "context_members": 3,
        "detector_epochs": 15,
        "decimate": 1,
        "threads": 1,
        # JIGSAWS has no fault-free trials to budget false alarms on (every trial has errors),
        # so its alarms keep the method's per-tick F1 thresholds
        "threshold_mode": "f1",
    },  # fmt: skip
    options={
        "context": {
            "channels": 96,
            "layers": 6,
            "dropout": 0.5,
            "chunk": 150,
            "batch_size": 8,
            "lr_step": 5,
            "smooth_weight": 0.15,
            "noise_std": 0.05,
            "time_warp": 0.1,
            # every training trial is learned from, for all 12 epochs: holding 15 % out for
            # early stopping cost 1.1-1.5 points per model under LOSO (docs/context_prior.md;
            # across surgeons, NP LOUO, it helped: docs/context.md)
            "val_fraction": 0.0,
            # the auxiliary gesture-progress regression (monitors.context.classifier): +0.3-0.7
            # point per model on both JIGSAWS tasks, nothing at run time (docs/notes.md)
            "phase_weight": 5.0,
            "patience": 4,  # (only with --context-option val_fraction=...)
            "label_smoothing": 0.0,
        },
    },  # the prior: monitors.context.priors.DEFAULTS (the same for every kind of data)
)
# docs/results.md's simulated Raven II runs: input at its native rate, a small classifier,
# few epochs. The models run at 20 Hz whatever the input rate; the evaluation keeps the faulty
# runs at their model ticks in memory (monitors.learn.recording.at_ticks), so 1 kHz needs no
# decimation.
RAVEN_1KHZ = Preset(
    "raven-1khz",
    "~1 kHz joint logs (Raven II / dVRK): native rate, one TCN 64x8 at 20 Hz, 10 epochs",
    values={
        "size": "small",
        "context_epochs": 10,
        # size small's detectors and these epochs shape only the library detectors and the
        # non-context baseline: the default shared detector has its own (shared_training)
        "detector_epochs": 5,
        "decimate": 1,
        "threads": 1,
        # hundreds of recordings: refitting the classifier on the validation part would add
        # ~50 s per fold of the paper grid's evaluation for little more data
        "refit_context": False,
    },  # fmt: skip
    options={
        # simulated paper grid (docs/results.md): with JIGSAWS' training aids (the MS-TCN
        # smoothing loss, the gesture-progress regression, noise and time warping) and 64
        # channels instead of size small's 32: gestures 93.1 -> 97.3 % (3 seeds), the
        # evaluation 18-21 min instead of 13 (docs/notes.md).
        # Whole recordings, not pieces: a demonstration's gestures sit at fractions of its
        # length, which 8 layers at 20 Hz (25.6 s) see from the start.
        "context": {
            "channels": 64,
            "smooth_weight": 0.15,
            "phase_weight": 5.0,
            "noise_std": 0.05,
            "time_warp": 0.1,
        },
    },
)
NONE = Preset("none", "no preset: the built-in defaults of every flag")
PRESETS: dict[str, Preset] = {p.name: p for p in (JIGSAWS_30HZ, RAVEN_1KHZ, NONE)}


@dataclass(frozen=True)
class DataKind:
    """What `detect` saw: the input rate, and whether the recordings carry joint angles."""

    rate_hz: float
    joints: bool

    def describe(self) -> str:
        return f"{self.rate_hz:g} Hz {'joint logs' if self.joints else 'kinematics'}"


def choose(kind: DataKind | None, name: str | None = None) -> Preset:
    """The preset for a kind of data (or the one named): below LOW_RATE_HZ jigsaws-30hz,
    else raven-1khz."""
    if name is not None:
        if name not in PRESETS:
            raise InputError(f"unknown preset {name!r} (one of {', '.join(sorted(PRESETS))})")
        return PRESETS[name]
    if kind is not None and kind.rate_hz < LOW_RATE_HZ:
        return JIGSAWS_30HZ
    return RAVEN_1KHZ


def recordings_kind(recs: Sequence[Recording]) -> DataKind:
    """The kind of a set of recordings: their median input rate (the rate train() gives the
    monitor), and whether every one carries joint angles."""
    rate = float(np.median([r.rate_hz for r in recs]))
    return DataKind(round(rate, 3), all(r.traj is not None for r in recs))


Config = TypeVar("Config")


def resolve(cfg: Config, preset: Preset) -> Config:
    """`cfg` (a monitors.learn.train.TrainConfig) with every BASE setting it leaves None taken
    from `preset` (else BASE), the preset's part options under those `cfg.extra` gives (the
    given ones win), and `preset` naming the preset used. Resolving twice changes nothing."""
    given = {f.name: getattr(cfg, f.name) for f in fields(cfg)}  # type: ignore[arg-type]
    values = {k: preset.values.get(k, v) if given[k] is None else given[k] for k, v in BASE.items()}
    user = dict(given["extra"] or {})
    extra = {}
    for part in [*user, *(p for p in preset.options if p not in user)]:
        ours = _part_options(preset, part, values["size"], given["classifier"])
        extra[part] = {**ours, **(user.get(part) or {})}
    return replace(cfg, **values, extra=extra, preset=preset.name)  # type: ignore[type-var]


def _part_options(preset: Preset, part: str, size: str, classifier: str) -> dict[str, Any]:
    """The preset's options of one part for a config of `size` and `classifier`."""
    options = dict(preset.options.get(part, {}))
    if part == "context" and classifier != "tcn":
        return {}  # the presets' classifier options are the TCN's (channels, layers, aids)
    if size != preset.values.get("size", BASE["size"]):
        for key in ARCHITECTURE.get(part, ()):
            options.pop(key, None)
    return options


def detect(path: str | Path) -> DataKind | None:
    """The kind of data in a folder: a JIGSAWS task folder (30 Hz kinematics), or the first
    MCAP log (its rate, and whether it holds joints or only kinematics); None when the folder
    holds neither (the loader then says what is wrong)."""
    path = Path(path)
    if (path / "kinematics").is_dir():
        return DataKind(30.0, False)  # JIGSAWS kinematics are recorded at 30 Hz
    logs = sorted(path.glob("*.mcap")) + sorted(path.glob("demos/*.mcap"))
    logs += sorted(path.glob("runs/*.mcap"))
    if not path.is_dir() or not logs:
        return None
    from twin.logs import read_log  # loaded on use, as monitors.learn.recording does

    log = read_log(logs[0])
    t = log.trajectory.t if log.trajectory is not None else log.t
    return DataKind(rate_of(np.asarray(t, float)), log.trajectory is not None)


def rate_of(t: np.ndarray) -> float:
    """Sample rate (Hz) from timestamps in seconds: the median step."""
    dt = np.diff(t)
    dt = dt[dt > 0]
    if not len(dt):
        raise InputError("cannot tell the sample rate: fewer than two distinct timestamps")
    return float(round(1.0 / float(np.median(dt)), 3))
