"""Training targets: a fault-free prefix of an erroneous gesture is never a positive."""

from __future__ import annotations

import numpy as np
import pytest

from monitors.detect.targets import training_weights
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import parse_scenario


def _faulty_run():
    demo = simulate_demo("raven2", 1, 2, demo_rng(0, 1, 2), 50.0, duration_s=20, seed=0)
    fault = {
        "target": "grasper_angle",
        "arm": "transfer",
        "window": {"at": "G5", "offset_ms": 800, "duration_ms": 3000},
        "value": {"ramp": 1.4, "theta": 0.001},
    }
    scn = parse_scenario({"id": "s", "faults": [fault]}, "test.yaml")
    return label(inject(demo, scn, np.random.default_rng(0)))


@pytest.mark.parametrize("mode", ["unsafe", "masked"])
def test_fault_free_prefix_is_never_a_training_positive(mode):
    run = _faulty_run()
    onset = int(np.flatnonzero(run.fault_active)[0])
    assert run.erroneous[:onset].any(), "the case needs an erroneous fault-free prefix"
    y, w = training_weights(run.erroneous, run.unsafe, mode)
    assert not np.any(y[:onset] & (w[:onset] > 0))
    assert np.all(y[onset:][run.unsafe[onset:]])  # after the onset the error is taught
    assert (w > 0).sum() >= run.unsafe.sum() and np.all(w[run.unsafe] == 1)


def test_modes_on_a_hand_made_case():
    err = np.array([0, 1, 1, 1, 1, 0], bool)
    uns = np.array([0, 0, 0, 1, 1, 0], bool)
    y, w = training_weights(err, uns, "masked")
    np.testing.assert_array_equal(y, err)
    np.testing.assert_array_equal(w, [1, 0, 0, 1, 1, 1])
    y, w = training_weights(err, uns, "unsafe")
    np.testing.assert_array_equal(y, uns)
    assert np.all(w == 1)
    y, _ = training_weights(err, uns, "method")  # the method's labels: the prefix is positive
    assert y[1]
    with pytest.raises(ValueError, match="unknown target mode"):
        training_weights(err, uns, "f1")
