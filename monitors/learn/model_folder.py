"""Model folders: `monitor.json` plus weight files, written and read without unpickling.

Layout of a model folder:
- `monitor.json`: format and version, the MonitorConfig (robots, arms, rates, features,
  detector groups, gesture set), the gesture prior (its "kind": markov or duration; none
  given = markov), the envelope's bounds, the thresholds per
  setup, training information and a fingerprint of the training data;
- `classifier.json` + `classifier.pt`: the gesture classifier;
- `detectors.json/.pt` and `non_context.json/.pt`: the error detectors (when the training
  data had errors); optional `*.onnx` files for onnxruntime inference; with the shared
  detector (the default) `shared_detector.json/.pt` in place of `detectors.*`.
Every `.pt` is read with `torch.load(weights_only=True)`. A folder that is missing, damaged,
or made for other robots, features or gestures gives a `ModelError` with one clear message.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from monitors.alarms.fusion import SETUPS
from monitors.alarms.policy import AlarmPolicy
from monitors.context.classifier import ContextError, load_classifier
from monitors.context.duration import DurationError
from monitors.context.markov import MarkovError
from monitors.context.priors import prior_from_dict, prior_to_dict
from monitors.detect.baseline_cnn import DetectorError, ErrorDetectors
from monitors.detect.shared_detector import SharedDetectorError
from monitors.detect.shared_training import GestureDetector
from monitors.envelope.envelope import Envelope, EnvelopeError
from monitors.learn.recording import Recording
from monitors.learn.train import MonitorBundle
from monitors.monitor import MonitorConfig
from robots.errors import InputError

FORMAT = "surgical-twin monitor"
VERSION = 1


class ModelError(InputError):
    """A model folder that cannot be used (missing, damaged, or mismatched with the data)."""


def fingerprint(recs: Sequence[Recording]) -> dict:
    """What the model was trained on: counts, a hash of the recording names and each
    recording's content fingerprint (`monitors.learn.model_fit.recording_fingerprint`)."""
    from monitors.learn.model_fit import recording_fingerprint  # (it imports this module)

    names = sorted(r.name for r in recs)
    digest = hashlib.sha256("\n".join(names).encode()).hexdigest()[:16]
    return {
        "n_recordings": len(recs),
        "names_sha256": digest,
        "n_samples": int(sum(len(r.t) for r in recs)),
        "recordings": sorted(recording_fingerprint(r) for r in recs),
    }


def save_bundle(bundle: MonitorBundle, folder: str | Path, onnx: bool = False) -> Path:
    """Write a model folder; returns the path of monitor.json."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("*.onnx"):  # from an earlier training: must not load beside these
        stale.unlink()
    bundle.classifier.save(folder / "classifier")
    parts = {}
    for name, det in (("detectors", bundle.detectors), ("non_context", bundle.non_context)):
        if getattr(det, "inputs", "window") == "gesture":  # the shared detector
            det.save(folder, "shared_detector")
            parts[name] = "shared_detector"
        elif det is not None:
            det.save(folder, name)
            if onnx:
                det.export_onnx(folder, name)
            parts[name] = name
    if onnx and hasattr(bundle.classifier, "export_onnx"):  # (ensembles run as "fast")
        bundle.classifier.export_onnx(folder / "classifier.onnx")
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "config": bundle.config.to_dict(),
        "prior": prior_to_dict(bundle.prior) if bundle.prior is not None else None,
        "envelope": bundle.envelope.to_dict() if bundle.envelope is not None else None,
        "thresholds": bundle.thresholds,
        "policies": {k: p.to_dict() for k, p in bundle.policies.items()},
        "parts": parts,
        "setups": list(bundle.setups),
        "onnx": bool(onnx),
        "info": bundle.info,
    }
    path = folder / "monitor.json"
    path.write_text(json.dumps(doc, indent=1))
    return path


BACKENDS = ("torch", "onnx", "fast")  # (the same names as monitors.context.classifier.BACKENDS)


def load_bundle(folder: str | Path, backend: str = "torch") -> MonitorBundle:
    """Read a model folder written by `save_bundle`.

    backend: "torch" (eager), "onnx" (classifier step and detectors under onnxruntime, one
    thread; needs save_bundle(onnx=True)) or "fast" (the fastest per part on one core as
    measured by `twin bench`: a TCN classifier's step in numpy, the rest as "onnx" when the
    folder has ONNX files, else eager torch).
    """
    folder = Path(folder)
    if backend not in BACKENDS:
        raise ModelError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    path = folder / "monitor.json"
    if not path.is_file():
        raise ModelError(f"{folder}: not a model folder (no monitor.json)")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ModelError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise ModelError(
            f"{path}: format {doc.get('format')!r} version {doc.get('version')!r}, "
            f"expected {FORMAT!r} version {VERSION}"
        )
    try:
        config = MonitorConfig(**doc["config"])
        prior = prior_from_dict(doc["prior"]) if doc.get("prior") else None
        envelope = Envelope.from_dict(doc["envelope"]) if doc.get("envelope") else None
        classifier = load_classifier(folder / "classifier")
        # "fast" takes what the folder has: ONNX files only when save_bundle(onnx=True) wrote
        # them. The graphs are loaded here; which backend runs is the streams' choice.
        onnx = backend == "onnx" or (backend == "fast" and bool(doc.get("onnx")))
        if onnx and hasattr(classifier, "attach_onnx"):  # (ensembles stay in torch)
            classifier.attach_onnx(folder / "classifier.onnx")
        parts = doc.get("parts", {})
        dbe = "onnx" if onnx else "torch"  # the detectors' backend
        det = _load_detectors(folder, parts.get("detectors"), dbe)
        nc = ErrorDetectors.load(folder, "non_context", dbe) if "non_context" in parts else None
    except (KeyError, TypeError) as exc:
        raise ModelError(f"{path}: incomplete ({type(exc).__name__}: {exc})") from None
    except ValueError as exc:  # e.g. an unknown setup in the config
        raise ModelError(f"{path}: {exc}") from None
    except (
        ContextError,
        DetectorError,
        EnvelopeError,
        MarkovError,
        DurationError,
        SharedDetectorError,
    ) as exc:
        raise ModelError(f"{folder}: {exc}") from None
    except (pickle.UnpicklingError, EOFError, RuntimeError, OSError, IndexError) as exc:
        # torch.load(weights_only=True) on a damaged or foreign .pt file (its restricted
        # unpickler raises IndexError on a cut or bit-flipped opcode stream: fuzzing found it)
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ModelError(f"{folder}: a weight file is damaged or not ours ({first})") from None
    thresholds, info = doc.get("thresholds", {}), doc.get("info", {})
    try:  # folders written before the alarm policy have none: thresholds then
        policies = {k: AlarmPolicy.from_dict(v) for k, v in (doc.get("policies") or {}).items()}
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelError(f"{path}: bad alarm policy ({type(exc).__name__}: {exc})") from None
    setups = doc.get("setups") or [s for s in SETUPS if nc is not None or s != "non-context"]
    return MonitorBundle(
        config, envelope, classifier, prior, det, nc, tuple(setups), thresholds, info, backend,
        policies,
    )  # fmt: skip


def _load_detectors(folder: Path, part: str | None, backend: str):
    """The context detectors a folder holds: the shared one, the library, or none."""
    if part == "shared_detector":
        return GestureDetector.load(folder, part)
    return ErrorDetectors.load(folder, "detectors", backend) if part else None


def check_compatible(config: MonitorConfig, rec: Recording, model: str = "model") -> None:
    """ModelError when a recording does not fit the model: robots, arms, features, gestures."""
    if config.robots and rec.traj is not None and rec.robots != config.robots:
        raise ModelError(
            f"{model} was trained for robots {config.robots}, log {rec.name!r} has {rec.robots}"
        )
    missing = set(config.arms) - set(rec.kin.arms)
    if missing:
        raise ModelError(f"{model} needs arm(s) {sorted(missing)}; log {rec.name!r} lacks them")
    needs_joints = "J" in config.detector_groups or config.features.get("joints", 0)
    if needs_joints and rec.traj is None:
        raise ModelError(f"{model} uses joint features; log {rec.name!r} has no joint stream")
    rate = rec.rate_hz
    if not 0.5 <= rate / config.input_rate_hz <= 2.0:
        raise ModelError(
            f"{model} was trained at {config.input_rate_hz:g} Hz input; "
            f"log {rec.name!r} is at {rate:g} Hz"
        )
    unknown = sorted(set(np.unique(rec.gesture)) - set(config.gestures) - {""})
    if unknown and config.gestures:
        raise ModelError(
            f"log {rec.name!r} has gestures {unknown} that {model} does not know "
            f"(it knows {', '.join(config.gestures)})"
        )
