"""An ensemble of causal gesture classifiers: the mean of their probabilities (still causal).

`GestureEnsemble(members).fit(...)` trains every member on the same data; `stream()` steps
them together and averages. Saved as `prefix.json` listing the members, each saved beside it;
`monitors.context.classifier.load_classifier` reads either form back.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from monitors.context.nets import (
    ContextError,
    NumpyTCNStream,
    TorchStream,
    _check_sample,
    model_paths,
)

if TYPE_CHECKING:
    from monitors.context.classifier import _CausalGestureClassifier


class _EnsembleStream:
    """Streams of the members; `step` averages their probabilities."""

    def __init__(self, streams: list[TorchStream]) -> None:
        self.streams = streams
        # compiled members share one input check (chosen once, not per tick)
        self._shared_check = all(isinstance(s, NumpyTCNStream) for s in streams)
        self._steps = [s.step_checked if self._shared_check else s.step for s in streams]

    def reset(self) -> None:
        for s in self.streams:
            s.reset()

    def step(self, x: np.ndarray) -> np.ndarray:
        if self._shared_check:
            x = _check_sample(x, self.streams[0].n_features)
        # summed in place: np.mean over a list costs ~20 us here
        out = np.array(self._steps[0](x), dtype=np.float64)
        for step in self._steps[1:]:
            out += step(x)
        out /= len(self._steps)
        return out


class GestureEnsemble:
    """Mean of the probabilities of several causal classifiers (still causal).

    `members` are unfitted classifiers (e.g. one configuration with different seeds); `fit`
    trains each on the same data. Members must end with the same classes and features.
    """

    kind = "ensemble"

    def __init__(self, members: Sequence[_CausalGestureClassifier]) -> None:
        self.members = list(members)

    def fit(self, X_list, y_list, feature_names=None, groups=None) -> GestureEnsemble:
        for m in self.members:
            m.fit(X_list, y_list, feature_names=feature_names, groups=groups)
        self._adopt()
        return self

    def _adopt(self) -> None:
        first = self.members[0]
        for m in self.members[1:]:
            if list(m.classes_) != list(first.classes_) or m.n_features_in_ != first.n_features_in_:
                raise ContextError("ensemble members disagree on classes or feature count")
        self.classes_ = first.classes_
        self.n_features_in_ = first.n_features_in_
        self.feature_names_in_ = first.feature_names_in_
        self.history_ = [m.history_ for m in self.members]

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return np.mean([m.predict_proba(X) for m in self.members], axis=0)

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[self.predict_proba(X).argmax(axis=1)]

    def stream(self, backend: str = "torch") -> _EnsembleStream:
        """The members' streams ("onnx": members have no graphs, they run as "fast")."""
        return _EnsembleStream(
            [m.stream("fast" if backend == "onnx" else backend) for m in self.members]
        )

    def save(self, prefix: str | Path) -> tuple[Path, Path]:
        """`prefix.json` lists the members, each saved as `prefix.m<i>.json/.pt`."""
        prefix = Path(prefix)
        names = []
        for i, m in enumerate(self.members):
            m.save(prefix.with_name(f"{prefix.name}.m{i}"))
            names.append(f"{prefix.name}.m{i}")
        jp = model_paths(prefix)[0]
        jp.write_text(json.dumps({"kind": self.kind, "members": names}, indent=1))
        return jp, model_paths(prefix.with_name(names[0]))[1]
