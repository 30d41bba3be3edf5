"""Tests of the self-training teacher (monitors/pseudo_labels.py) on synthetic recordings
built here, where a gesture's cue comes at its end: only a model that sees the future can
name a gesture from its start (tiny TCNs, seconds)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from monitors.context import TCNGestureClassifier
from monitors.pseudo_labels import (
    FREQ_FLOOR,
    _class_freq,
    fit_backward,
    label_unannotated,
    teacher_classes,
    teacher_proba,
    unannotated,
)
from monitors.train import TrainConfig, _fit_context, _teacher_labels, _Ticked

torch.set_num_threads(1)
SEG, CUE = 20, 6  # segment length, and how many of its last frames carry the cue


def cue_at_end(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Recordings of 10 segments; gesture k lifts feature k in its last CUE frames only."""
    Xs, ys = [], []
    for _ in range(n):
        g = rng.permutation(np.repeat(np.arange(3), 4))[:10]
        x = rng.normal(0.0, 0.3, (10 * SEG, 3)).astype(np.float32)
        for s, k in enumerate(g):
            x[s * SEG + SEG - CUE : (s + 1) * SEG, k] += 2.0
        Xs.append(x)
        ys.append(np.array([f"G{k + 1}" for k in np.repeat(g, SEG)]))
    return Xs, ys


def tiny(seed: int) -> TCNGestureClassifier:
    return TCNGestureClassifier(channels=12, layers=4, epochs=30, lr=2e-2, lr_step=15,
                                batch_size=4, dropout=0.0, val_fraction=0.0, seed=seed)  # fmt: skip


@pytest.fixture(scope="module")
def experts():
    rng = np.random.default_rng(0)
    Xs, ys = cue_at_end(rng, 10)
    forward = tiny(0).fit(Xs, ys)
    backward = fit_backward(tiny(1), Xs, ys)
    return forward, backward, cue_at_end(rng, 3)


def test_unannotated_finds_recordings_without_a_labelled_frame():
    ys = [np.array(["", "G1"]), np.array(["", ""]), np.array([], dtype=str), np.array(["G2"])]
    assert unannotated(ys) == [1, 2]


def test_teacher_sees_what_the_causal_classifier_cannot(experts):
    forward, backward, (Xt, yt) = experts
    freq = np.full(3, 1 / 3)
    q = np.concatenate([teacher_proba(forward, backward, x, freq) for x in Xt])
    p = np.concatenate([forward.predict_proba(x) for x in Xt])
    y = np.concatenate(yt)
    acc_teacher = np.mean(forward.classes_[q.argmax(1)] == y)
    acc_forward = np.mean(forward.classes_[p.argmax(1)] == y)
    assert np.allclose(q.sum(axis=1), 1.0)
    assert acc_teacher > 0.9
    assert acc_teacher > acc_forward + 0.2  # the forward one only knows at the cue


def test_label_unannotated_fills_those_and_keeps_the_rest(experts):
    forward, backward, (Xt, yt) = experts
    given = [yt[0], np.full(len(yt[1]), ""), yt[2]]
    out = label_unannotated(Xt, given, forward, backward)
    assert np.array_equal(out[0], yt[0]) and np.array_equal(out[2], yt[2])
    assert np.mean(out[1] == yt[1]) > 0.9
    assert set(np.unique(out[1])) <= set(forward.classes_)


def test_fit_backward_learns_from_annotated_recordings_only():
    rng = np.random.default_rng(3)
    Xs, ys = cue_at_end(rng, 4)
    ys[1] = np.full(len(ys[1]), "")
    m = fit_backward(TCNGestureClassifier(channels=4, layers=2, epochs=1, val_fraction=0.0), Xs, ys)
    x = np.concatenate([Xs[i] for i in (0, 2, 3)])
    assert np.allclose(m.mean_, x.mean(axis=0), atol=1e-5)  # normalised on those three


def test_train_teacher_labels_only_when_some_recordings_lack_annotation():
    rng = np.random.default_rng(4)
    Xs, ys = cue_at_end(rng, 4)
    cfg = replace(TrainConfig(), size="tiny", context_epochs=2)
    assert _teacher_labels(Xs, ys, cfg) is ys  # all annotated: nothing to teach
    blank = [np.full(len(y), "") for y in ys]
    assert _teacher_labels(Xs, blank, cfg) is blank  # none annotated: no teacher to train
    some = [ys[0], ys[1], ys[2], blank[3]]
    out = _teacher_labels(Xs, some, cfg)
    assert all(np.array_equal(out[i], some[i]) for i in range(3))
    assert (out[3] != "").all() and set(np.unique(out[3])) <= {"G1", "G2", "G3"}


def test_experts_that_know_different_gestures_are_combined_over_both(experts):
    forward, _, (Xt, yt) = experts
    rng = np.random.default_rng(5)
    Xs, ys = cue_at_end(rng, 10)
    ys = [np.where(y == "G3", "G7", y) for y in ys]  # the backward expert knows G7, not G3
    backward = fit_backward(tiny(1), Xs, ys)
    assert list(teacher_classes(forward, backward)) == ["G1", "G2", "G3", "G7"]
    q = teacher_proba(forward, backward, Xt[0], np.full(4, 0.25))
    assert q.shape == (len(Xt[0]), 4) and np.allclose(q.sum(axis=1), 1.0)
    out = label_unannotated([Xt[0]], [np.full(len(Xt[0]), "")], forward, backward)[0]
    truth = yt[0]
    assert np.mean(out[truth != "G3"] == truth[truth != "G3"]) > 0.9  # both agree there


def test_fit_context_leaves_unlabelled_recordings_out_only_when_self_training():
    rng = np.random.default_rng(6)
    Xs, ys = cue_at_end(rng, 4)
    ys[3] = np.full(len(ys[3]), "")
    ticked = [
        _Ticked(x, x, y, np.zeros(len(y), bool), np.zeros(len(y), bool))
        for x, y in zip(Xs, ys, strict=True)
    ]
    cfg = replace(TrainConfig(), size="tiny", context_epochs=1, prior="none", self_train=True)
    every, annotated = np.concatenate(Xs).mean(axis=0), np.concatenate(Xs[:3]).mean(axis=0)
    plain, _ = _fit_context(ticked, replace(cfg, self_train=False), 10.0)
    assert np.allclose(plain.mean_, every, atol=1e-5)  # as before self-training existed
    routing, _ = _fit_context(ticked, cfg, 10.0, teach=False)
    assert np.allclose(routing.mean_, annotated, atol=1e-5)
    taught, _ = _fit_context(ticked, cfg, 10.0)
    assert np.allclose(taught.mean_, every, atol=1e-5)


class Fixed:
    """An expert whose posterior is the same at every tick: the teacher's arithmetic alone."""

    def __init__(self, classes: list[str], p: list[float]) -> None:
        self.classes_, self.p = np.array(classes), np.asarray(p, float)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return np.tile(self.p, (len(X), 1))


def test_teacher_divides_the_gesture_frequency_out_once():
    both = Fixed(["G1", "G2"], [0.6, 0.4])
    q = teacher_proba(both, both, np.zeros((3, 2)), np.array([0.75, 0.25]))
    # 0.36 / 0.75 = 0.48 against 0.16 / 0.25 = 0.64: each expert's posterior already carries
    # the frequency, so the product would count it twice
    assert np.allclose(q, [[0.48 / 1.12, 0.64 / 1.12]] * 3)


def test_a_gesture_one_expert_never_saw_is_taught_only_where_the_other_is_sure():
    forward = Fixed(["G1", "G2"], [0.5, 0.5])
    freq = np.full(3, 1 / 3)
    unsure = Fixed(["G1", "G2", "G3"], [0.2, 0.2, 0.6])
    assert teacher_proba(forward, unsure, np.zeros((1, 2)), freq).argmax() != 2
    sure = Fixed(["G1", "G2", "G3"], [0.0005, 0.0005, 0.999])
    assert teacher_proba(forward, sure, np.zeros((1, 2)), freq).argmax() == 2


def test_gesture_frequencies_are_floored_and_uniform_without_labels():
    classes = np.array(["G1", "G2", "G3"])
    y = [np.array(["G1"] * 1999 + ["G2"]), np.array(["", ""])]
    assert np.allclose(_class_freq(classes, y), [0.9995, FREQ_FLOOR, FREQ_FLOOR])
    assert np.allclose(_class_freq(classes, [np.array(["", ""])]), [1 / 3] * 3)
