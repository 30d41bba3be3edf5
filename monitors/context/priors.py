"""The gesture prior a monitor filters its classifier's output with: which kind, fitted how.

Kinds (`TrainConfig.prior`, `twin train/evaluate --prior`):
- "duration" (default): `monitors.context.duration.DurationPrior`, the explicit-duration
(semi-Markov)
  forward filter, fed lag-compensated probabilities (lead_gain 1 over lead_s 0.2 s), with
  freq_power 0.5 and temperature 0.5 (docs/context_prior.md "Lag compensation": on the
  JIGSAWS LOSO folds of the cached TCNs it is within -0.1..+0.5 point of the raw classifier's
  accuracy, with +8..+24 edit points and boundary jitter -80..-150 ms; without the
  compensation, freq_power 0.25 / temperature 0.33, the filter was 0.5-1.2 points below raw
  and 240-320 ms late);
- "markov": `monitors.context.markov.MarkovPrior` (geometric durations), as before;
- "none": no prior, the classifier's own argmax.

Both priors share one interface: `classes_`, `filter(probs)` (batch) and `stream().step(p)`
(streaming), `to_dict`/`from_dict`. `prior_to_dict` tags the record with its "kind";
`prior_from_dict` reads a record without one (model folders written before) as markov.
`temperature="calibrated"` (a prior option) fits the duration prior's temperature on the
classifier's own early-stopping validation trials (`val_groups_`, monitors/context/calibration.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from monitors.context.calibration import TemperatureScaler
from monitors.context.duration import DurationPrior
from monitors.context.markov import MarkovError, MarkovPrior

PRIORS = ("duration", "markov", "none")
DEFAULT_PRIOR = "duration"
DEFAULTS: dict[str, dict[str, Any]] = {
    # docs/context_prior.md "Lag compensation": within ~0.5 point of raw, jitter -80..-150 ms
    "duration": {"freq_power": 0.5, "temperature": 0.5, "lead_gain": 1.0, "lead_s": 0.2},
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
