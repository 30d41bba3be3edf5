"""The false-alarm-budgeted alarm policy: threshold rule, hysteresis, duration, events."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import poisson

from monitors.alarms.policy import LEVEL_FLOOR, AlarmPolicy, sustained_level, upper_quantile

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


def test_every_envelope_violation_is_an_event_and_the_budget_counts_them():
    # one G5 episode, the envelope violated at samples 3-5 and again at 12-13: two events
    # (a flicker before a fault must not swallow the violation the fault causes)
    t, g = np.arange(20) / RATE, np.full(20, "G5")
    env = np.zeros(20, bool)
    env[3:6] = env[12:14] = True
    for off_ratio in (0.8, 0.0):  # an infinite level clears when the violation ends
        envelope = AlarmPolicy(off_ratio=off_ratio, min_duration_s=0.0).envelope_policy()
        alarm, event = envelope.run(t, g, None, env)
        np.testing.assert_array_equal(alarm, env)
        np.testing.assert_array_equal(np.flatnonzero(event), [3, 12])
        stream = envelope.stream()
        steps = [stream.step(float(x), "G5", None, bool(v)) for x, v in zip(t, env, strict=True)]
        np.testing.assert_array_equal([e for _, e in steps], event)
    # the learned source keeps one event per episode
    learned = AlarmPolicy(min_duration_s=0.0)
    learned.thresholds_ = {"G5": 0.5}
    _, event = learned.run(t, g, env.astype(float))
    np.testing.assert_array_equal(np.flatnonzero(event), [3])
    # fit spends both envelope events of the episode
    fitted = AlarmPolicy(fa_per_min=30.0, min_duration_s=0.0)
    fitted.fit(np.zeros(20), g, t, np.zeros(20, int), env)
    assert fitted.report_["G5"]["envelope_events"] == 2


def test_the_budget_is_split_between_the_sources_so_the_total_holds():
    """The hybrid's two sources raise their own events (the fusion runs the envelope's policy
    and the learned one side by side): the envelope's validation events are spent first and
    the learned level gets the rest, so envelope + learned events meet the budget."""
    rng = np.random.default_rng(3)
    s, g, t, rid = _episodes(rng, 100, 10, 40, gestures=("G5",))
    env = np.zeros(len(s), bool)
    alone = AlarmPolicy(fa_per_min=1.0, min_duration_s=0.0).fit(s, g, t, rid)
    # the envelope fires once in 2 % of episodes: 0.3 / min of the 1.0 / min budget
    starts = np.flatnonzero(rng.random(1000) < 0.02) * 40
    env[starts + 5] = True
    joint = AlarmPolicy(fa_per_min=1.0, min_duration_s=0.0).fit(s, g, t, rid, env)
    assert joint.thresholds_["G5"] > alone.thresholds_["G5"]
    _, env_event = joint.envelope_policy().run(t, g, None, env, rid)
    _, learned_event = joint.run(t, g, s, None, rid)
    minutes = len(t) / RATE / 60
    fired = len(starts)  # every violation is an envelope event (one sample each, apart)
    assert env_event.sum() == fired
    total = (env_event.sum() + learned_event.sum()) / minutes
    assert abs(total - 1.0) < 0.15  # both sources together meet the budget
    assert joint.report_["G5"]["envelope_events"] == fired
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


def test_levels_stay_above_the_fault_free_range_and_the_noise_floor():
    """Where the budget allows less than one validation event the level is above every
    fault-free episode (the rate below it is extrapolated, not measured), and no level sits
    on a score's noise floor (a detector that saw no error scores ~0 everywhere)."""
    rng = np.random.default_rng(11)
    s, g, t, rid = _episodes(rng, 5, 4, 40)  # 10 episodes per gesture, 4 s each
    s[g == "G11"] *= 0.002  # the noise floor of a score that never learned G11
    policy = AlarmPolicy(fa_per_min=0.2, min_duration_s=0.0).fit(s, g, t, rid)
    for gesture in ("G5", "G11"):
        top = s[g == gesture].max()  # min_duration 0: an episode's level is its maximum
        assert policy.thresholds_[gesture] > top
        assert policy.report_[gesture]["validation_events"] == 0
    assert policy.thresholds_["G11"] >= LEVEL_FLOOR
    # a budget that allows several validation events is measured, not floored at the top
    loose = AlarmPolicy(fa_per_min=60.0, min_duration_s=0.0).fit(s, g, t, rid)
    assert loose.thresholds_["G5"] < s[g == "G5"].max()
    assert loose.report_["G5"]["validation_events"] > 1


def test_only_the_learned_gestures_raise_learned_alarms():
    rng = np.random.default_rng(12)
    s, g, t, rid = _episodes(rng, 20, 4, 40)
    policy = AlarmPolicy(fa_per_min=5.0, min_duration_s=0.0)
    policy.fit(s, g, t, rid, learned_gestures={"G5"})
    assert math.isfinite(policy.threshold("G5"))
    assert policy.threshold("G11") == math.inf  # never erred in training
    assert policy.threshold("G3") == math.inf  # absent from validation: not the pooled level
    _, event = policy.run(t, g, s, None, rid)
    assert event.any() and not event[g == "G11"].any()
    again = AlarmPolicy.from_dict(policy.to_dict())
    assert again.learned_gestures_ == {"G5"} and again.threshold("G11") == math.inf
    # an older model folder (no list): every gesture with a level may raise one
    old = {"fa_per_min": 0.2, "off_ratio": 0.8, "min_duration_s": 0.1, "thresholds": {"G11": 0.5}}
    assert AlarmPolicy.from_dict(old).threshold("G11") == 0.5


def test_an_extrapolated_level_is_exceeded_by_new_episodes_at_the_budgets_rate():
    """Three fault-free episodes per gesture say little about where a fourth may reach: with
    logit-normal episode levels (a spread shared by the gestures) the fitted levels are
    exceeded by fresh episodes at about the budget's per-episode rate, not at the ~25 %
    that the largest of three levels would give."""
    rng = np.random.default_rng(13)
    sigma, n_g, per = 0.8, 30, 3
    means = rng.normal(-1.0, 1.5, n_g)
    names = [f"G{k}" for k in range(n_g)]

    def draw(n_rec: int):
        z = means[None, :] + sigma * rng.standard_normal((n_rec, n_g))
        s = np.repeat(1 / (1 + np.exp(-z.ravel())), 10)  # constant 1 s episodes at 10 Hz
        g = np.tile(np.repeat(names, 10), n_rec)
        t = np.tile(np.arange(10 * n_g) / RATE, n_rec)
        return s, g, t, np.repeat(np.arange(n_rec), 10 * n_g)

    policy = AlarmPolicy(fa_per_min=0.6, min_duration_s=0.0).fit(*draw(per))
    p = 0.6 / 60  # per 1 s episode
    s, g, t, rid = draw(2000)
    _, event = policy.run(t, g, s, None, rid)
    rate = event.sum() / (2000 * n_g)
    assert 0.3 * p < rate < 3 * p
    s3, g3, t3, r3 = draw(per)  # the largest of three levels alone, for comparison
    tops = {name: s3[g3 == name].max() for name in names}
    top_rate = np.mean([np.mean(s[g == name][::10] > tops[name]) for name in names])
    assert top_rate > 10 * p
