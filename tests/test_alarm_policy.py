"""The false-alarm-budgeted alarm policy: threshold rule, hysteresis, duration, events."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import poisson

from monitors.alarms.policy import AlarmPolicy, sustained_level, upper_quantile

RATE = 10.0  # Hz


def _episodes(rng, n_rec: int, per_rec: int, samples: int, gestures=("G5", "G11")):
    """Recordings of alternating gestures, each episode `samples` iid U(0,1) scores, so an
    episode's maximum follows Beta(samples, 1): P(max >= x) = 1 - x**samples."""
    n = per_rec * samples
    t = np.tile(np.arange(n) / RATE, n_rec)
    g = np.tile(np.repeat([gestures[k % len(gestures)] for k in range(per_rec)], samples), n_rec)
    rid = np.repeat(np.arange(n_rec), n)
    return rng.random(n_rec * n), g, t, rid


def _events_per_min(policy, s, g, t, rid) -> tuple[int, float]:
    _, event = policy.run(t, g, s, None, rid)
    minutes = len(t) / RATE / 60.0
    return int(event.sum()), minutes


def test_thresholds_give_the_asked_false_alarm_rate_within_poisson_noise():
    rng = np.random.default_rng(7)
    samples = 40  # 4 s episodes
    policy = AlarmPolicy(fa_per_min=0.5, min_duration_s=0.0)
    policy.fit(*_episodes(rng, 200, 10, samples))
    # the known quantile: p = 0.5/min * (4 s / 60) per episode, level x with 1 - x^40 = p
    p = 0.5 * samples / RATE / 60
    expected = (1 - p) ** (1 / samples)
    for g in ("G5", "G11"):
        assert policy.thresholds_[g] == pytest.approx(expected, abs=2e-3)
    k, minutes = _events_per_min(policy, *_episodes(rng, 400, 10, samples))
    mu = 0.5 * minutes  # 133 expected events
    assert poisson.ppf(0.001, mu) <= k <= poisson.ppf(0.999, mu)


def test_budget_is_per_gesture_minutes_and_unseen_gestures_use_the_pooled_level():
    rng = np.random.default_rng(1)
    s, g, t, rid = _episodes(rng, 100, 10, 40)
    policy = AlarmPolicy(fa_per_min=0.2, min_duration_s=0.0).fit(s, g, t, rid)
    rep = policy.report_
    assert rep["G5"]["minutes"] == pytest.approx(100 * 5 * 4 / 60)
    assert rep["*"]["episodes"] == 1000
    assert rep["G5"]["allowed_events"] + rep["G11"]["allowed_events"] == pytest.approx(
        rep["*"]["allowed_events"]
    )
    assert policy.threshold("G2") == policy.thresholds_["*"]
    assert all(type(g) is str for g in policy.thresholds_)  # JSON-ready keys


def test_hysteresis_holds_the_alarm_until_the_off_level():
    policy = AlarmPolicy(off_ratio=0.5, min_duration_s=0.0)
    policy.thresholds_ = {"G5": 0.8}
    s = np.array([0.1, 0.85, 0.7, 0.5, 0.41, 0.39, 0.7, 0.9, 0.1])
    t = np.arange(len(s)) / RATE
    alarm, event = policy.run(t, np.full(len(s), "G5"), s)
    # on at 0.85, held through 0.7/0.5/0.41 (>= 0.4), off at 0.39, back on at 0.9 only
    np.testing.assert_array_equal(alarm, [0, 1, 1, 1, 1, 0, 0, 1, 0])
    np.testing.assert_array_equal(np.flatnonzero(event), [1])  # one event per episode


def test_minimum_duration_filters_short_spikes():
    policy = AlarmPolicy(off_ratio=1.0, min_duration_s=0.2)
    policy.thresholds_ = {"G5": 0.5}
    s = np.array([0, 0.9, 0.9, 0, 0.9, 0.9, 0.9, 0.9, 0])  # a 0.1 s spike, then 0.3 s
    t = np.arange(len(s)) / RATE
    alarm, event = policy.run(t, np.full(len(s), "G5"), s)
    np.testing.assert_array_equal(alarm, [0, 0, 0, 0, 0, 0, 1, 1, 0])
    assert np.flatnonzero(event).tolist() == [6]
    assert sustained_level(t, s, 0.2) == pytest.approx(0.9)
    assert sustained_level(t[:4], s[:4], 0.2) == 0.0  # the spike never lasts 0.2 s


def test_one_event_per_episode_and_a_new_episode_resets():
    policy = AlarmPolicy(off_ratio=1.0, min_duration_s=0.0)
    policy.thresholds_ = {"G5": 0.5, "G11": 0.5}
    s = np.array([0.9, 0.1, 0.9, 0.1, 0.9, 0.9, 0.1, 0.9])
    g = np.array(["G5"] * 4 + ["G11"] * 4)
    alarm, event = policy.run(np.arange(8) / RATE, g, s)
    np.testing.assert_array_equal(alarm, s > 0.5)
    np.testing.assert_array_equal(np.flatnonzero(event), [0, 4])
    # the same gesture in another recording is another episode
    _, event = policy.run(np.arange(8) / RATE, np.full(8, "G5"), s, None, np.repeat([0, 1], 4))
    np.testing.assert_array_equal(np.flatnonzero(event), [0, 4])


def test_joint_tuning_lets_envelope_episodes_spend_the_budget_first():
    rng = np.random.default_rng(3)
    s, g, t, rid = _episodes(rng, 100, 10, 40, gestures=("G5",))
    env = np.zeros(len(s), bool)
    alone = AlarmPolicy(fa_per_min=1.0, min_duration_s=0.0).fit(s, g, t, rid)
    # the envelope fires once in 2 % of episodes: 0.3 / min of the 1.0 / min budget
    starts = np.flatnonzero(rng.random(1000) < 0.02) * 40
    env[starts + 5] = True
    joint = AlarmPolicy(fa_per_min=1.0, min_duration_s=0.0).fit(s, g, t, rid, env)
    assert joint.thresholds_["G5"] > alone.thresholds_["G5"]
    _, event = joint.run(t, g, s, env, rid)
    minutes = len(t) / RATE / 60
    assert abs(event.sum() / minutes - 1.0) < 0.15  # both sources together meet the budget
    # an envelope that alone exceeds the budget leaves nothing for the score
    env[::40] = True
    spent = AlarmPolicy(fa_per_min=1.0, min_duration_s=0.0).fit(s, g, t, rid, env)
    assert spent.thresholds_["G5"] == math.inf


def test_streaming_equals_batch():
    rng = np.random.default_rng(5)
    n = 3000
    t = np.cumsum(rng.choice([0.01, 0.02, 0.05], n))  # irregular steps (dropped packets)
    g = np.repeat(rng.choice(["G2", "G5", "G11"], n // 50), 50)
    s = np.clip(np.cumsum(rng.normal(0, 0.08, n)) % 1.0, 0, 1)
    env = rng.random(n) < 0.01
    rid = np.repeat([0, 1, 2], n // 3)
    policy = AlarmPolicy(off_ratio=0.7, min_duration_s=0.07)
    policy.thresholds_ = {"G2": 0.6, "G5": 0.8, "*": 0.7}
    alarm, event = policy.run(t, g, s, env, rid)
    a2, e2 = np.zeros(n, bool), np.zeros(n, bool)
    for r in range(3):
        st = policy.stream()
        for i in np.flatnonzero(rid == r):
            a2[i], e2[i] = st.step(float(t[i]), str(g[i]), float(s[i]), bool(env[i]))
    np.testing.assert_array_equal(alarm, a2)
    np.testing.assert_array_equal(event, e2)
    assert 5 < event.sum() < alarm.sum()  # the case is not trivial


def test_fit_level_predicts_exactly_which_fault_free_episodes_alarm():
    rng = np.random.default_rng(11)
    s, g, t, rid = _episodes(rng, 30, 6, 20)
    s = np.convolve(s, np.ones(3) / 3, mode="same")  # some persistence
    policy = AlarmPolicy(fa_per_min=2.0, min_duration_s=0.15).fit(s, g, t, rid)
    _, event = policy.run(t, g, s, None, rid)
    predicted = sum(v["validation_events"] for k, v in policy.report_.items() if k != "*")
    assert event.sum() == predicted > 0


def test_quantile_edges_and_serialisation():
    assert upper_quantile(np.array([]), 0.1) == math.inf
    assert upper_quantile(np.array([-np.inf, -np.inf]), 0.1) == math.inf
    assert upper_quantile(np.array([0.0, 1.0, 2.0, 3.0, 4.0]), 0.25) == pytest.approx(3.0)
    assert upper_quantile(np.array([0.1, np.inf, np.inf]), 0.2) == math.inf
    p = AlarmPolicy(0.3, 0.6, 0.05)
    p.thresholds_ = {"G5": 0.9, "G11": math.inf}
    q = AlarmPolicy.from_dict(p.to_dict())
    assert q.thresholds_ == p.thresholds_ and (q.fa_per_min, q.off_ratio) == (0.3, 0.6)
    with pytest.raises(ValueError, match="off_ratio"):
        AlarmPolicy(off_ratio=1.5)
