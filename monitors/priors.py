"""The gesture prior a monitor filters its classifier's output with: which kind, fitted how.

Kinds (`TrainConfig.prior`, `twin train/evaluate --prior`):
- "duration" (default): `monitors.duration.DurationPrior`, the explicit-duration (semi-Markov)
  forward filter, with freq_power 0.25 and temperature 0.33 (docs/context_prior.md: on the
  JIGSAWS LOSO folds it keeps accuracy within 0.5-1.0 point of the raw classifier, NP 74.83
  vs 75.31 %, KT 82.05 vs 83.01 %, and raises the edit score by 31.6 / 14.4; the geometric
  Markov prior with its defaults loses 17.7 / 3.5 points at no better an edit score, NP 59.3
  vs 71.7, KT 76.3 both);
- "markov": `monitors.markov.MarkovPrior` (geometric durations), as before;
- "none": no prior, the classifier's own argmax.

Both priors share one interface: `classes_`, `filter(probs)` (batch) and `stream().step(p)`
(streaming), `to_dict`/`from_dict`. `prior_to_dict` tags the record with its "kind";
`prior_from_dict` reads a record without one (model folders written before) as markov.
`temperature="calibrated"` (a prior option) fits the duration prior's temperature on the
classifier's own early-stopping validation trials (`val_groups_`, monitors/calibration.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from monitors.calibration import TemperatureScaler
from monitors.duration import DurationPrior
from monitors.markov import MarkovError, MarkovPrior

PRIORS = ("duration", "markov", "none")
DEFAULT_PRIOR = "duration"
DEFAULTS: dict[str, dict[str, Any]] = {
    "duration": {"freq_power": 0.25, "temperature": 0.33},  # docs/context_prior.md
    "markov": {},
}
PriorModel = MarkovPrior | DurationPrior  # (on main both now derive from markov.GesturePrior)
_CLASSES = {"markov": MarkovPrior, "duration": DurationPrior}


def prior_kind(prior: PriorModel | None) -> str:
    """ "markov", "duration" or "none"."""
    if prior is None:
        return "none"
    return "duration" if isinstance(prior, DurationPrior) else "markov"


def check_kind(kind: str) -> str:
    if kind not in PRIORS:
        raise MarkovError(f"unknown prior {kind!r} (one of {', '.join(PRIORS)})")
    return kind


def fit_prior(
    kind: str,
    labels: Sequence[np.ndarray],
    rate_hz: float,
    classes: Sequence[str],
    options: Mapping[str, Any] | None = None,
    classifier: Any = None,
    inputs: Sequence[np.ndarray] | None = None,
) -> PriorModel | None:
    """The prior of `kind` fitted on per-recording label sequences at `rate_hz` (None for
    "none"). `options` override the kind's DEFAULTS; a duration prior's
    `temperature="calibrated"` needs the fitted `classifier` and its training `inputs`."""
    if check_kind(kind) == "none":
        return None
    opts = {**DEFAULTS[kind], **(options or {})}
    if opts.get("temperature") == "calibrated":
        opts["temperature"] = calibrated_temperature(classifier, inputs, labels)
    try:
        prior = _CLASSES[kind](**opts)
    except TypeError as e:  # an option the prior does not take
        raise MarkovError(f"--prior-option for the {kind} prior: {e}") from None
    return prior.fit(labels, rate_hz, classes)


def calibrated_temperature(
    classifier: Any, inputs: Sequence[np.ndarray] | None, labels: Sequence[np.ndarray]
) -> float:
    """Temperature of the classifier's probabilities on its early-stopping validation arrays
    (`val_groups_`: indices into the arrays it was fitted on); 1.0 when it held none out."""
    val = list(getattr(classifier, "val_groups_", []))
    if inputs is None or not val:
        return 1.0
    probs = [classifier.predict_proba(inputs[i]) for i in val]
    scaler = TemperatureScaler().fit(probs, [labels[i] for i in val], classifier.classes_)
    return float(scaler.temperature_)


def prior_to_dict(prior: PriorModel) -> dict[str, Any]:
    """The prior's JSON record with its "kind"."""
    return {"kind": prior_kind(prior), **prior.to_dict()}


def prior_from_dict(d: Mapping[str, Any]) -> PriorModel:
    """A prior from its record; a record without "kind" (older model folders) is markov."""
    d = dict(d)
    kind = d.pop("kind", "markov")
    if kind not in _CLASSES:
        raise MarkovError(f"prior record of unknown kind {kind!r} (markov or duration)")
    return _CLASSES[kind].from_dict(d)
