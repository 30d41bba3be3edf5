"""Gesture labels for the training recordings that carry none (self-training).

A transcription is the costly part of a recording, and some recordings have none: 12 of
JIGSAWS Needle_Passing's 40 (all five of user G's), 3 of Knot_Tying's 39. The causal
classifier learns nothing from them: its loss reads labelled frames only. Here an offline
teacher labels them, and the classifier then learns from them as from the others.

The teacher may look at the whole recording, since it only labels training data: a forward
classifier (the causal one, trained on the annotated recordings) and a backward one (the
same kind, trained on the annotated recordings played backwards) are combined as a product
of experts, p(g | x_1..N) ~ p_fwd(g | x_1..t) p_bwd(g | x_t..N) / f(g), with f the gestures'
frame frequencies in the training labels (each expert's posterior already carries the class
prior once). Its label at each tick is the most likely gesture.

Measured on JIGSAWS (docs/context_prior.md "Labels for the untranscribed recordings"): the
teacher is 1.8-2.0 points more accurate than the forward classifier alone on held-out
trials, and the causal students gain raw accuracy on cached folds, but the product's
accuracy with the gesture prior does not move (-0.03 points over four task x split
settings), so `TrainConfig.self_train` is off by default (`--self-train`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from twin.types import gesture_key

__all__ = [
    "fit_backward",
    "fit_forward",
    "label_unannotated",
    "teacher_classes",
    "teacher_proba",
    "unannotated",
]

FREQ_FLOOR = 1e-3  # a gesture rarer than this in the training labels is not boosted further


def unannotated(y_list: Sequence[np.ndarray]) -> list[int]:
    """Indices of the label arrays without a single labelled ("" = unlabelled) frame."""
    return [i for i, y in enumerate(y_list) if not (np.asarray(y).astype(str) != "").any()]


def fit_forward(model: Any, X_list: Sequence[np.ndarray], y_list: Sequence[np.ndarray]) -> Any:
    """`model` fitted on the annotated recordings (the teacher's first expert)."""
    return _fit_annotated(model, X_list, y_list, step=1)


def fit_backward(model: Any, X_list: Sequence[np.ndarray], y_list: Sequence[np.ndarray]) -> Any:
    """`model` fitted on the annotated recordings played backwards (the teacher's second
    expert: at tick t it has seen t..N)."""
    return _fit_annotated(model, X_list, y_list, step=-1)


def _fit_annotated(model: Any, X_list: Sequence, y_list: Sequence, step: int) -> Any:
    blank = set(unannotated(y_list))
    keep = [i for i in range(len(X_list)) if i not in blank]
    model.fit([np.asarray(X_list[i])[::step].copy() for i in keep],
              [np.asarray(y_list[i])[::step].copy() for i in keep])  # fmt: skip
    return model


def _class_freq(classes: np.ndarray, y_list: Sequence[np.ndarray]) -> np.ndarray:
    y = np.concatenate([np.asarray(v).astype(str) for v in y_list])
    y = y[y != ""]
    if not len(y):  # nothing annotated to count: no gesture is favoured
        return np.full(len(classes), 1.0 / len(classes))
    return np.maximum(np.array([np.mean(y == c) for c in classes]), FREQ_FLOOR)


def teacher_classes(forward: Any, backward: Any) -> np.ndarray:
    """The gestures either expert knows (they may differ when one saw a rare gesture the
    other's training data lacks), in G-number order."""
    return np.array(sorted({*map(str, forward.classes_), *map(str, backward.classes_)},
                           key=gesture_key))  # fmt: skip


def _on(classes: np.ndarray, model: Any, p: np.ndarray) -> np.ndarray:
    """`p` [N, C_model] spread over `classes`; a gesture the model does not know gets the
    floor: the teacher then gives it only where the other expert is all but sure of it (a
    gesture one expert never saw is rare, and a wrong label teaches the student wrongly)."""
    col = {g: i for i, g in enumerate(classes)}
    out = np.full((len(p), len(classes)), FREQ_FLOOR)
    out[:, [col[str(g)] for g in model.classes_]] = p
    return out


def teacher_proba(forward: Any, backward: Any, X: np.ndarray, freq: np.ndarray) -> np.ndarray:
    """The offline posterior [N, C] of one recording over `teacher_classes`: p_fwd p_bwd / f
    (`freq` [C] in that order), normalised."""
    classes = teacher_classes(forward, backward)
    pf = _on(classes, forward, forward.predict_proba(X))
    pb = _on(classes, backward, backward.predict_proba(np.asarray(X)[::-1].copy())[::-1])
    q = pf * pb / freq
    return q / q.sum(axis=1, keepdims=True)


def label_unannotated(
    X_list: Sequence[np.ndarray], y_list: Sequence[np.ndarray], forward: Any, backward: Any
) -> list[np.ndarray]:
    """`y_list` with every unannotated recording labelled by the teacher (the others as
    given); `forward` and `backward` are fitted classifiers (`fit_backward`)."""
    out = [np.asarray(y).astype(str) for y in y_list]
    classes = teacher_classes(forward, backward)
    freq = _class_freq(classes, out)
    for i in unannotated(out):
        out[i] = classes[teacher_proba(forward, backward, X_list[i], freq).argmax(1)]
    return out
