"""The kinematic safety envelope: robot rules, learned per-gesture rules, streaming == batch."""

from __future__ import annotations

import json

import numpy as np
import pytest

import robots
from monitors.envelope.envelope import (
    LEARNED_RULES,
    ROBOT_RULES,
    Envelope,
    EnvelopeConfig,
    EnvelopeError,
)
from twin.kinematics import Twin
from twin.types import GRIP, POS, VEL, ArmJoints, Kinematics, Trajectory

RATE = 100.0
ARMS = {"left": "dvrk_psm", "right": "dvrk_psm"}
PSM = robots.load("dvrk_psm")


def demo(seed: int, n: int = 900) -> Trajectory:
    """Smooth two-arm PSM motion; G1 (tight grasp, jaw ~0.2), G2 (wide jaw 0.1..1.3), G3.

    Demonstrations differ by small phase offsets (seeded), so each gesture has a usual region.
    """
    rng = np.random.default_rng(seed)
    base = np.random.default_rng(1234).uniform(0, 2 * np.pi, (2, 6))
    t = np.arange(n) / RATE
    mid, amp = 0.5 * (PSM.lower + PSM.upper), 0.08 * (PSM.upper - PSM.lower)
    gesture = np.array(["G1"] * (n // 3) + ["G2"] * (n // 3) + ["G3"] * (n - 2 * (n // 3)))
    arms = {}
    for k, arm in enumerate(ARMS):
        phase = base[k] + rng.normal(0, 0.05, 6)
        q = mid + amp * np.sin(2 * np.pi * 0.25 * t[:, None] + phase)
        jaw = smooth_jaw(t, gesture)
        arms[arm] = ArmJoints("dvrk_psm", q, jaw)
    return Trajectory(t, arms, gesture=gesture)


def smooth_jaw(t: np.ndarray, gesture: np.ndarray) -> np.ndarray:
    """Continuous jaw: G1 ~0.2 (+-0.01), G2 swings 0.2..1.3, G3 settles from 1.3 to 0.4."""
    t2, t3 = t[gesture == "G2"][0], t[gesture == "G3"][0]
    g1 = 0.2 + 0.01 * np.sin(2 * np.pi * t / (t2 - t[0]))
    g2 = 0.2 + 0.55 * (1 - np.cos(2 * np.pi * 1.5 * (t - t2) / (t3 - t2)))
    g3 = 0.4 + 0.9 * np.exp(-(t - t3) / 0.3)
    return np.select([gesture == "G1", gesture == "G2"], [g1, g2], g3)


def replace_arm(traj: Trajectory, arm: str, q=None, jaw=None) -> Trajectory:
    a = traj.arms[arm]
    new = ArmJoints(a.robot, a.q if q is None else q, a.jaw if jaw is None else jaw)
    return Trajectory(traj.t, {**traj.arms, arm: new}, gesture=traj.gesture, meta=traj.meta)


def kin_of(traj: Trajectory) -> Kinematics:
    return Twin(traj.robots()).run(traj)


@pytest.fixture(scope="module")
def fitted() -> Envelope:
    config = EnvelopeConfig(learned=LEARNED_RULES)  # all, with the opt-in region rule
    return Envelope(ARMS, RATE, config).fit([demo(s) for s in range(3)])


def fired(res, rules=ROBOT_RULES + LEARNED_RULES) -> set[str]:
    return {r for r in rules if res.rule_violated(r).any()}


# ---- learned, context-specific rules ------------------------------------------------------


def test_fault_free_stream_trips_no_rule(fitted):
    traj = demo(7)
    res = fitted.run(kin_of(traj), traj, traj.gesture)
    assert not res.any.any(), [
        v.explanation for v in res.sample(int(res.any.argmax())).violations()
    ]


def test_injected_grasper_fault_trips_the_gesture_rule_in_that_gesture(fitted):
    traj = demo(7)
    jaw = traj.arms["left"].jaw.copy()
    g1 = np.flatnonzero(traj.gesture == "G1")
    start = g1[50]
    # a slow opening to 0.8 rad (0.0025 rad per sample: no jump, no abnormal per-sample change)
    jaw[start : g1[-1] + 1] += np.minimum(0.6, 0.0025 * np.arange(g1[-1] + 1 - start))
    bad = replace_arm(traj, "left", jaw=jaw)
    res = fitted.run(kin_of(bad), bad, bad.gesture)
    g1_mask = bad.gesture == "G1"
    in_g1 = {r for r in ROBOT_RULES + LEARNED_RULES if res.rule_violated(r)[g1_mask].any()}
    assert in_g1 == {"gesture_grasper"}  # (the jaw's drop back to 0.2 as G2 begins is a jump)
    hit = res.rule_violated("gesture_grasper", "left")
    assert not res.rule_violated("gesture_grasper", "right").any()
    first = int(np.argmax(hit))
    assert set(bad.gesture[hit]) == {"G1"} and start < first < start + 40
    v = [v for v in res.sample(start + 245).violations() if v.rule == "gesture_grasper"][0]
    assert v.arm == "left" and v.value == pytest.approx(0.8, abs=0.02) and v.bound < 0.5
    assert "G1" in v.explanation and "above upper bound" in v.explanation
    reasons = res.first_violations()
    assert reasons[first].startswith("gesture_grasper (left)") and reasons[start] is None


def test_same_opening_is_normal_in_a_wide_gesture(fitted):
    """The opening that trips G1 is inside G2's learned range: the context selects bounds."""
    traj = demo(7)
    jaw = traj.arms["left"].jaw.copy()
    g2 = traj.gesture == "G2"
    jaw[g2] = 1.2
    bad = replace_arm(traj, "left", jaw=jaw)
    kin = kin_of(bad)
    assert not fitted.run(kin, bad, bad.gesture).rule_violated("gesture_grasper").any()
    as_g1 = np.where(g2, "G1", bad.gesture)
    assert fitted.run(kin, bad, as_g1).rule_violated("gesture_grasper")[g2].all()


def test_region_rule_fires_far_from_the_gestures_usual_place(fitted):
    traj = demo(7)
    kin = kin_of(traj)
    moved = kin.arms["left"].copy()
    g3 = np.flatnonzero(traj.gesture == "G3")
    moved[g3, POS] += np.array([0.0, 0.0, 0.01]) * np.linspace(0, 1, len(g3))[:, None]
    res = fitted.run(Kinematics(kin.t, {**kin.arms, "left": moved}), traj, traj.gesture)
    hit = res.rule_violated("gesture_region", "left")
    assert hit.any() and set(traj.gesture[hit]) == {"G3"}


def test_unknown_gesture_uses_pooled_bounds(fitted):
    traj = demo(7)
    kin = kin_of(traj)
    res = fitted.run(kin, traj, np.full(len(traj), "G11"))
    pooled = fitted.run(kin, traj, None)
    np.testing.assert_array_equal(res.upper, pooled.upper)
    assert not res.any.any()


def test_fit_leaves_out_erroneous_and_faulty_samples():
    traj = demo(1)
    jaw = traj.arms["left"].jaw.copy()
    g1 = traj.gesture == "G1"
    jaw[np.flatnonzero(g1)[:50]] = 1.3
    marked = replace_arm(traj, "left", jaw=jaw).with_labels(
        erroneous=np.isin(np.arange(len(traj)), np.flatnonzero(g1)[:50])
    )
    bad = marked.erroneous

    def g1_upper(env: Envelope) -> float:  # left arm, gesture_grasper
        return env.upper_[env.gestures_.index("G1"), 0, 0]

    assert g1_upper(Envelope(ARMS, RATE).fit([marked])) < 0.5  # the 1.3 rad samples left out
    kin = kin_of(marked)
    assert g1_upper(Envelope(ARMS, RATE).fit([kin], [marked.gesture])) > 1.3  # kept
    assert g1_upper(Envelope(ARMS, RATE).fit([kin], [marked.gesture], exclude=[bad])) < 0.5


# ---- robot rules ----------------------------------------------------------------------------


def _joint_case(rule: str, traj: Trajectory) -> Trajectory:
    q = traj.arms["left"].q.copy()
    jaw = traj.arms["left"].jaw.copy()
    t = traj.t
    s = slice(300, 600)
    if rule == "joint_position":  # slow drift of the wrist pitch past its upper limit
        q[:, 4] += np.clip((t - 2.0) / 4.0, 0, 1) * (PSM.upper[4] - q[:, 4].min() + 0.05)
    elif rule == "joint_velocity":  # 0.5 rad of outer yaw in 0.1 s
        q[:, 0] += 0.5 * np.clip((t - 4.0) / 0.1, 0, 1)
    elif rule == "joint_acceleration":  # 6 Hz tremor: |v| <= 1.9 rad/s, |a| ~ 70 rad/s^2
        q[s, 0] += 0.05 * np.sin(2 * np.pi * 6.0 * (t[s] - t[s][0]))
    elif rule == "grasper_range":  # jaw slowly opened past 1.396 rad
        jaw = np.minimum(jaw + np.clip((t - 2.0) / 3.0, 0, 1) * 1.3, 1.5)
    elif rule == "jump_grasper":  # a 0.6 rad step within the jaw range
        jaw = jaw.copy()
        jaw[450:] += 0.6
        jaw = np.minimum(jaw, 1.35)
    elif rule == "workspace":  # insertion slowly 5 cm deeper
        q[:, 2] += np.clip((t - 2.0) / 4.0, 0, 1) * 0.05
    return replace_arm(traj, "left", q=q, jaw=jaw)


def _box(kin: Kinematics) -> dict:
    p = {a: kin.arms[a][:, POS] for a in kin.arms}
    return {a: [list(v.min(0) - 0.03), list(v.max(0) + 0.03)] for a, v in p.items()}


@pytest.mark.parametrize(
    "rule",
    ["joint_position", "joint_velocity", "joint_acceleration", "grasper_range", "jump_grasper",
     "workspace"],
)  # fmt: skip
def test_robot_rule_fires_on_a_stream_that_violates_it(rule):
    clean = demo(3)
    kc = kin_of(clean)
    env = Envelope(ARMS, RATE, EnvelopeConfig(workspace=_box(kc)))
    assert fired(env.run(kc, clean)) == set()
    bad = _joint_case(rule, clean)
    res = env.run(kin_of(bad), bad)
    assert rule in fired(res)
    assert not res.violated[:, [r.arm == "right" for r in res.table.rows]].any()
    if rule in ("joint_position", "grasper_range", "jump_grasper", "workspace"):
        assert fired(res) == {rule}  # slow or pure faults trip nothing else


def test_tool_speed_and_position_jump_rules_on_kinematics():
    clean = demo(3)
    kin = kin_of(clean)
    env = Envelope(ARMS, RATE)
    assert fired(env.run(kin)) == set()
    fast = kin.arms["left"].copy()
    fast[400:420, VEL] = [1.5, 0.0, 0.0]  # recorded velocity above 1 m/s
    res = env.run(Kinematics(kin.t, {**kin.arms, "left": fast}))
    assert fired(res) == {"tool_speed"} and res.rule_violated("tool_speed").sum() == 20
    jump = kin.arms["left"].copy()
    jump[500:, 0] += 0.01  # a 1 cm jump in one sample (bound 6 mm at 100 Hz)
    res = env.run(Kinematics(kin.t, {**kin.arms, "left": jump}))
    assert fired(res) == {"jump_position"} and np.flatnonzero(res.any).tolist() == [500]


def test_default_bounds_scale_with_rate():
    assert Envelope(ARMS, 30.0).run  # constructing is enough; check the jump bounds
    hi30 = Envelope(ARMS, 30.0)._hi_robot[0]
    hi1k = Envelope(ARMS, 1000.0)._hi_robot[0]
    nq = PSM.nq
    assert hi30[3 * nq + 2] == pytest.approx(0.02) and hi1k[3 * nq + 2] == pytest.approx(0.001)
    assert hi30[3 * nq + 3] == pytest.approx(1.5) and hi1k[3 * nq + 3] == pytest.approx(0.045)
    assert Envelope(ARMS, 1000.0).lag == 10 and Envelope(ARMS, 30.0).lag == 1


def test_joint_rules_are_skipped_without_a_joint_stream(fitted):
    traj = demo(7)
    res = fitted.run(kin_of(traj), None, traj.gesture)
    cols = res.columns("joint_velocity")
    assert np.isnan(res.values[:, cols]).all() and not res.violated[:, cols].any()
    text = [v.explanation for v in res.sample(100).verdicts() if v.rule == "joint_position"]
    assert len(text) == 12 and all("skipped" in s and "no joint stream" in s for s in text)


def test_unfitted_envelope_has_no_learned_or_workspace_bounds():
    traj = demo(7)
    res = Envelope(ARMS, RATE).run(kin_of(traj), traj, traj.gesture)
    for rule in LEARNED_RULES + ("workspace",):
        assert np.isinf(res.upper[:, res.columns(rule)]).all()


# ---- streaming == batch, serialisation, bad input ----------------------------------------------


def _stream(env, traj, kin, joints=True):
    st = env.stream()
    out = []
    for i in range(len(kin)):
        q = {a: traj.arms[a].q[i] for a in ARMS} if joints else None
        jaw = {a: traj.arms[a].jaw[i] for a in ARMS} if joints else None
        s = st.step(kin.t[i], {a: kin.arms[a][i] for a in ARMS}, q, jaw, traj.gesture[i])
        out.append((s.values, s.violated, s.upper, s.first_violation()))
    return [np.array(x) for x in zip(*out, strict=True)]


@pytest.mark.parametrize("joints", [True, False])
@pytest.mark.parametrize("rate", [RATE, 1000.0])
def test_streaming_equals_batch(fitted, joints, rate):
    traj = demo(5, n=400)
    jaw = traj.arms["left"].jaw.copy()
    jaw[100:140] = 1.2  # some violations in the stream, too
    traj = replace_arm(traj, "left", jaw=jaw)
    traj = Trajectory(traj.t * RATE / rate, traj.arms, gesture=traj.gesture)
    env = Envelope.from_dict(fitted.to_dict() | {"rate_hz": rate})
    kin = kin_of(traj)
    res = env.run(kin, traj if joints else None, traj.gesture)
    values, violated, upper, reasons = _stream(env, traj, kin, joints)
    np.testing.assert_array_equal(values, res.values)  # NaN where not yet defined, too
    np.testing.assert_array_equal(violated, res.violated)
    np.testing.assert_array_equal(upper, res.upper)
    assert list(reasons) == res.first_violations()
    assert res.violated.any()


def test_to_dict_is_strict_json_and_round_trips(fitted):
    d = json.loads(json.dumps(fitted.to_dict(), allow_nan=False))
    env = Envelope.from_dict(d)
    traj = demo(7)
    kin = kin_of(traj)
    a, b = fitted.run(kin, traj, traj.gesture), env.run(kin, traj, traj.gesture)
    np.testing.assert_array_equal(a.upper, b.upper)
    np.testing.assert_array_equal(a.values, b.values)
    assert env.gestures_ == ["*", "G1", "G2", "G3"]


def test_bad_input_raises_clearly(fitted):
    traj = demo(7, n=50)
    kin = kin_of(traj)
    with pytest.raises(EnvelopeError, match="lack arm"):
        fitted.run(Kinematics(kin.t, {"left": kin.arms["left"]}))
    broken = kin.arms["right"].copy()
    broken[7, GRIP] = np.nan
    with pytest.raises(EnvelopeError, match="'right', sample 7"):
        fitted.run(Kinematics(kin.t, {**kin.arms, "right": broken}))
    with pytest.raises(EnvelopeError, match="gesture labels"):
        fitted.run(kin, traj, traj.gesture[:-1])
    st = fitted.stream()
    st.step(0.0, {a: kin.arms[a][0] for a in ARMS})
    with pytest.raises(EnvelopeError, match="sample 1: time"):
        st.step(0.0, {a: kin.arms[a][1] for a in ARMS})
    with pytest.raises(EnvelopeError, match="arm 'right'"):
        st.step(1.0, {"left": kin.arms["left"][1]})
    with pytest.raises(EnvelopeError, match="arm 'left'"):
        st.step(1.0, {a: kin.arms[a][1] for a in ARMS}, {"left": np.zeros(5)}, None)
    with pytest.raises(EnvelopeError, match="unknown learned rule"):
        Envelope(ARMS, RATE, EnvelopeConfig(learned=("gesture_colour",)))
    with pytest.raises(EnvelopeError, match="missing key 'upper_'"):
        Envelope.from_dict({k: v for k, v in fitted.to_dict().items() if k != "upper_"})
    with pytest.raises(EnvelopeError, match="unknown key"):
        EnvelopeConfig.from_dict({"tool_sped": 1.0})
    with pytest.raises(EnvelopeError, match="unknown rule 'tool_sped'"):
        fitted.run(kin).rule_violated("tool_sped")
    with pytest.raises(EnvelopeError, match="rate_hz"):
        Envelope(ARMS, 0.0)


def test_stream_with_and_without_joints_mixed_and_the_array_path(fitted):
    """Samples without joints reset the joint rules' history; `step_arrays` (the monitor's
    path) gives what `step` gives; the batch with joints agrees where both have joints."""
    traj = demo(5, n=200)
    kin = kin_of(traj)
    a, b = fitted.stream(), fitted.stream()
    K = np.zeros((2, 19))
    Q = np.zeros((2, PSM.nq))
    J = np.zeros(2)
    for i in range(len(kin)):
        joints = not 60 <= i < 70
        q = {x: traj.arms[x].q[i] for x in ARMS} if joints else None
        jaw = {x: traj.arms[x].jaw[i] for x in ARMS} if joints else None
        s = a.step(kin.t[i], {x: kin.arms[x][i] for x in ARMS}, q, jaw, traj.gesture[i])
        for k, x in enumerate(ARMS):
            K[k], Q[k], J[k] = kin.arms[x][i], traj.arms[x].q[i], traj.arms[x].jaw[i]
        n = b.step_arrays(kin.t[i], K, Q, J, joints, traj.gesture[i])
        got = b.sample()
        np.testing.assert_array_equal(got.values, s.values)
        np.testing.assert_array_equal(got.violated, s.violated)
        assert n == s.violated.sum()
        vel = s.values[fitted.layout.joint_velocity]
        assert np.isnan(vel).all() == (not joints or i in (0, 70))


def test_first_violations_are_built_when_read(fitted):
    from monitors.envelope.rules import FirstViolations, violated_flags

    traj = demo(5, n=300)
    jaw = traj.arms["left"].jaw.copy()
    jaw[100:140] = 1.2
    traj = replace_arm(traj, "left", jaw=jaw)
    res = fitted.run(kin_of(traj), traj, traj.gesture)
    first = res.first_violations()
    assert isinstance(first, FirstViolations) and len(first) == len(traj.t)
    eager = [res.sample(i).first_violation() for i in range(len(traj.t))]
    assert first == eager and eager == first  # compares as a list, both ways
    assert first[-1] == eager[-1] and first[95:105] == eager[95:105]
    np.testing.assert_array_equal(violated_flags(first), [e is not None for e in eager])
    np.testing.assert_array_equal(violated_flags(eager), violated_flags(first))
    with pytest.raises(IndexError):
        first[len(traj.t)]
    assert res.any.any() and not first == eager[:-1]


def test_a_refused_sample_leaves_the_envelope_stream_as_it_was(fitted):
    traj = demo(7, n=40)
    kin = kin_of(traj)
    a, b = fitted.stream(), fitted.stream()

    def step(st, i, k=None):
        q = {x: traj.arms[x].q[i] for x in ARMS}
        jaw = {x: traj.arms[x].jaw[i] for x in ARMS}
        return st.step(kin.t[i], k or {x: kin.arms[x][i] for x in ARMS}, q, jaw, "G1")

    for i in range(20):
        step(a, i), step(b, i)
    bad = {x: kin.arms[x][20].copy() for x in ARMS}
    bad["right"][POS] = np.nan
    with pytest.raises(EnvelopeError, match="sample 20: non-finite kinematics"):
        step(a, 20, bad)
    for i in range(20, 40):
        np.testing.assert_array_equal(step(a, i).values, step(b, i).values)
