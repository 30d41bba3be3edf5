"""The shared label vocabulary of twin/types.py: gesture order, run lengths, change points."""

from __future__ import annotations

import numpy as np

from twin.types import changes, gesture_array, gesture_key, runs, sorted_gestures, true_runs


def test_gesture_key_orders_by_number_then_other_names():
    names = ["G10", "G2", "other", "G1", "G15", "G9"]
    assert sorted(names, key=gesture_key) == ["G1", "G2", "G9", "G10", "G15", "other"]
    assert sorted_gestures(["G11", "", "G3", "G11"]) == ["G3", "G11"]


def test_gesture_array_never_truncates():
    a = gesture_array(["G1", "a_long_gesture_name"])
    assert a.tolist() == ["G1", "a_long_gesture_name"]
    assert gesture_array(None, 3).tolist() == ["", "", ""]


def test_runs_of_one_and_of_several_label_arrays():
    g = np.array(["G1", "G1", "G2", "G2", "G2", "G1"])
    assert runs(g) == [(0, 2), (2, 5), (5, 6)]
    rec = np.array([0, 0, 0, 1, 1, 1])
    # A run also ends where the second array changes (inside the G2 run).
    assert runs(g, rec) == [(0, 2), (2, 3), (3, 5), (5, 6)]
    assert runs([]) == []
    assert runs(["a"]) == [(0, 1)]


def test_changes_and_true_runs():
    assert changes([(1, "a"), (1, "a"), (0, "a"), (0, "b")]) == [0, 2, 3]
    assert changes([]) == []
    assert true_runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]
