"""Causal labels (twin.labels, the consequence model): fault_active and unsafe."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import parse_scenario
from twin.labels import unsafe_labels
from twin.types import Trajectory


@pytest.fixture(scope="module")
def demo() -> Trajectory:
    """A short simulated Raven II Block Transfer at 50 Hz (the scenarios' own simulator)."""
    return simulate_demo("raven2", 1, 1, demo_rng(0, 1, 1), 50.0, duration_s=20, seed=0)


def _run(demo: Trajectory, *faults: dict) -> Trajectory:
    scn = parse_scenario({"id": "s", "faults": list(faults)}, "test.yaml")
    return label(inject(demo, scn, np.random.default_rng(0)))


def _grasper(at: str, target: float, offset_ms: float = 500, duration_ms: float | None = 3000):
    w = {"at": at, "offset_ms": offset_ms}
    if duration_ms is not None:
        w["duration_ms"] = duration_ms
    return {
        "target": "grasper_angle",
        "arm": "transfer",
        "window": w,
        "value": {"ramp": target, "theta": 0.001},
    }


def test_unsafe_starts_at_the_fault_onset_never_before(demo):
    run = _run(demo, _grasper("G5", 1.4))
    assert [e["type"] for e in run.meta["errors"]] == ["block-drop"]
    onset = int(np.flatnonzero(run.fault_active)[0])
    first_unsafe = int(np.flatnonzero(run.unsafe)[0])
    assert first_unsafe == onset
    assert run.meta["errors"][0]["fault_onset"] == pytest.approx(run.t[onset])
    # the method's label covers the whole gesture, the fault-free prefix included
    err = np.flatnonzero(run.erroneous)
    assert err[0] < onset and not run.unsafe[:onset].any()
    # unsafe ends where the error's gesture ends
    assert np.flatnonzero(run.unsafe)[-1] == err[-1]
    assert not (run.unsafe & ~run.erroneous).any()  # fault began inside the erroneous gesture


def test_fault_before_the_erroneous_gesture_makes_unsafe_span_gestures(demo):
    # the grasper opens from late G6 on: the block drops in G6 or G5, unsafe from the onset
    run = _run(demo, _grasper("G6", 1.5, offset_ms=0, duration_ms=None))
    assert run.meta["errors"], "expected an error"
    onset = np.flatnonzero(run.fault_active)[0]
    assert np.flatnonzero(run.unsafe)[0] == onset
    assert run.unsafe[np.flatnonzero(run.erroneous)[-1]]


def test_fault_free_run_has_no_causal_labels(demo):
    clean = label(demo)
    assert not clean.fault_active.any() and not clean.unsafe.any() and not clean.erroneous.any()


def test_benign_fault_is_active_but_never_unsafe(demo):
    run = _run(demo, _grasper("G5", 0.5))  # the jaw closes a little more: harmless
    assert run.meta["errors"] == []
    assert run.fault_active.any() and not run.unsafe.any()


def test_drop_fault_keeps_labels_aligned(demo):
    run = _run(demo, {"target": "drop", "window": {"at": "G5"}, "probability": 0.5})
    assert len(run.fault_active) == len(run.t) < len(demo.t)
    assert run.fault_active.any() and not run.unsafe.any()


def test_error_without_a_preceding_fault_is_unsafe_from_the_error_time():
    t = np.arange(10.0)
    erroneous = np.array([0, 0, 0, 1, 1, 1, 1, 0, 0, 0], bool)
    onset = np.where(erroneous, 4.0, np.nan)
    unsafe, onsets = unsafe_labels(t, np.zeros(10, bool), erroneous, onset)
    np.testing.assert_array_equal(np.flatnonzero(unsafe), [4, 5, 6])
    assert onsets == [None]
    # a fault that began before, ended, and a later one before the error: the later one counts
    active = np.array([1, 0, 1, 1, 0, 0, 0, 0, 0, 0], bool)
    unsafe, onsets = unsafe_labels(t, active, erroneous, onset)
    np.testing.assert_array_equal(np.flatnonzero(unsafe), [2, 3, 4, 5, 6])
    assert onsets == [2.0]


def test_without_faults_or_error_times_unsafe_is_the_erroneous_gesture():
    # JIGSAWS: whole-gesture labels, no injected faults, no error time inside a gesture
    t = np.arange(8) / 30.0
    err = np.array([0, 1, 1, 0, 0, 1, 1, 1], bool)
    unsafe, onsets = unsafe_labels(t, np.zeros(8, bool), err, None)
    np.testing.assert_array_equal(unsafe, err)
    assert onsets == [None, None]
