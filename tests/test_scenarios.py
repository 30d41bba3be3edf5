"""Fault scenarios: validation, each fault's effect, the consequence model, campaigns (CLI)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_CAMPAIGN

import robots
from scenarios.block_transfer import world_tool_positions
from scenarios.campaign import load_campaign
from scenarios.consequence import ConsequenceParams, consequences, label, thresholds
from scenarios.faults import inject
from scenarios.schema import ScenarioError, load_scenario, parse_scenario
from twin.cli import main
from twin.fk import batch_poses
from twin.types import ArmJoints, Trajectory

LIBRARY = Path(__file__).resolve().parents[1] / "scenarios" / "library"
QA = np.array([0.6, 1.4, 0.40, 0.0, 0.1, 0.0])  # at the block
QB = np.array([0.9, 1.2, 0.38, 0.3, -0.1, 0.0])  # above the receptacle


def synthetic(rate: float = 100.0, T: float = 30.0) -> Trajectory:
    """A Block Transfer on a Raven II left arm: grasp at QA, carry to QB, release, hold."""
    r = robots.load("raven2_left")
    t = np.arange(int(T * rate)) / rate
    f = t / T
    s = np.clip((f - 0.45) / 0.27, 0, 1)
    q = QA + (s * s * (3 - 2 * s))[:, None] * (QB - QA)
    knots = [0, 0.1, 0.3, 0.4, 0.74, 0.78, 1]
    jaw = np.interp(f, knots, [0.4, 0.8, 0.8, 0.2, 0.2, 1.2, 1.2])
    gesture = np.select([f < 0.2, f < 0.45, f < 0.5, f < 0.72], ["G12", "G2", "G6", "G5"], "G11")
    P = batch_poses(r, np.stack([QA, QB]))[:, :3, 3]
    # world placements: the left tip 30 mm above the table at the grasp, the idle right arm's
    # base 100 mm to the side of the left one (the consequence model checks collisions)
    lift = np.array([0.0, 0.0, 0.03 - P[0, 2]])
    left, right = np.eye(4), np.eye(4)
    left[:3, 3], right[:3, 3] = lift, lift + [0.1, 0.0, 0.0]
    P = P + lift
    meta = {
        "robot": "raven2",
        "task": "block_transfer",
        "subject": "S1",
        "trial": 1,
        "rate_hz": rate,
        "seed": 0,
        "transfer_arm": "left",
        "bases": {"left": left.tolist(), "right": right.tolist()},
        "block": {"position": P[0].tolist(), "size": 0.01},
        "receptacle": {"position": P[1].tolist(), "radius": 0.015},
    }
    arms = {
        "left": ArmJoints("raven2_left", q, jaw),
        "right": ArmJoints("raven2_right", np.tile(QA, (len(t), 1)), np.full(len(t), 0.3)),
    }
    return Trajectory(t, arms, gesture=gesture, meta=meta)


def scenario(*faults: dict, sid: str = "s") -> object:
    return parse_scenario({"id": sid, "faults": list(faults)}, "test.yaml")


def window(a: float, b: float) -> dict:
    return {"start": a, "end": b}


def idx(traj: Trajectory, a: float, b: float) -> slice:
    i0, i1 = np.searchsorted(traj.t, [a * traj.duration, b * traj.duration])
    return slice(int(i0), int(i1))


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("fault", "where", "expected"),
    [
        (
            {
                "target": "grasper_angle",
                "arm": "left",
                "window": {"start": "x", "end": 0.7},
                "value": {"jump": 1.0},
            },
            "faults[1].window.start",
            "a finite number",
        ),
        (
            {"target": "grasper_angle", "window": window(0.1, 0.2), "value": {"jump": 1.0}},
            "faults[1].arm",
            "missing",
        ),
        (
            {
                "target": "grasper_angle",
                "arm": "left",
                "window": window(0.6, 0.5),
                "value": {"jump": 1.0},
            },
            "faults[1].window.end",
            "after start",
        ),
        (
            {"target": "gripper", "arm": "left", "window": window(0.1, 0.2)},
            "faults[1].target",
            "grasper_angle, cartesian",
        ),
        (
            {
                "target": "cartesian",
                "arm": "left",
                "window": window(0.1, 0.2),
                "value": {"jump": 0.01},
            },
            "faults[1].value",
            "exactly one of ramp, offset",
        ),
        (
            {
                "target": "grasper_angle",
                "arm": "left",
                "window": {"at": "G99"},
                "value": {"jump": 1.0},
            },
            "faults[1].window.at",
            "G1..G15",
        ),
        (
            {
                "target": "grasper_angle",
                "arm": "left",
                "window": window(0.1, 0.2),
                "value": {"ramp": [1.0, 0.5], "theta": 0.001},
            },
            "faults[1].value.ramp",
            "low <= high",
        ),
        (
            {"target": "delay", "window": window(0.1, 0.2), "delay_ms": 5, "delay": 5},
            "faults[1].delay",
            "one of the keys",
        ),
    ],
)
def test_validation_errors_name_file_key_path_and_expectation(tmp_path, fault, where, expected):
    ok = {"target": "freeze", "window": window(0.1, 0.2)}
    path = tmp_path / "bad.yaml"
    import yaml

    path.write_text(yaml.safe_dump({"id": "bad", "faults": [ok, fault]}))
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert str(path) in msg and where in msg and expected in msg, msg


def test_missing_top_level_key_and_bad_yaml(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("id: x\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: faults: expected this key"):
        load_scenario(p)
    p.write_text("id: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML at line"):
        load_scenario(p)


CAMPAIGNS = (
    "paper_grid.yaml",
    "demo_campaign.yaml",
    "generalisation.yaml",
    "subtle.yaml",
    "fault_free.yaml",
)


def test_library_scenarios_load():
    files = sorted(LIBRARY.glob("*.yaml"))
    assert len(files) >= 8
    targets = {f.target for p in files if p.name not in CAMPAIGNS for f in load_scenario(p).faults}
    assert targets == {"grasper_angle", "cartesian", "joint", "drop", "delay", "freeze", "noise"}
    for name in CAMPAIGNS[:4]:
        assert load_campaign(LIBRARY / name).blocks


def test_cli_bad_scenario_exits_2(tmp_path, capsys):
    p = tmp_path / "bad.yaml"
    p.write_text("id: x\nfaults:\n  - {target: freeze, window: {start: 0.5, end: 2}}\n")
    assert main(["inject", str(p), str(tmp_path / "in.mcap"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml: faults[0].window.end: expected a number in [0.0, 1.0], got 2" in err


# ---------------------------------------------------------------- fault effects


def test_grasper_ramp_approaches_target_by_theta_and_holds():
    tr = synthetic(rate=100.0)
    scn = scenario(
        {
            "id": "g",
            "target": "grasper_angle",
            "arm": "transfer",
            "window": window(0.55, 0.70),
            "value": {"ramp": 1.0, "theta": 0.001},
        }
    )
    out = inject(tr, scn, np.random.default_rng(0))
    sl = idx(tr, 0.55, 0.70)
    jaw, ref = out.arms["left"].jaw, tr.arms["left"].jaw
    step = 0.001 * 1000 / 100  # per sample at 100 Hz: the same 1 rad/s as 1e-3 at 1 kHz
    np.testing.assert_allclose(np.diff(jaw[sl])[:50], step, atol=1e-12)
    assert jaw[sl.stop - 1] == pytest.approx(1.0)
    outside = np.ones(len(tr), bool)
    outside[sl] = False
    np.testing.assert_array_equal(jaw[outside], ref[outside])
    assert set(out.fault[sl]) == {"g"} and set(out.fault[outside]) == {""}
    np.testing.assert_array_equal(out.arms["left"].q, tr.arms["left"].q)


def test_joint_offset_jump_and_clipping():
    tr = synthetic()
    sl = idx(tr, 0.3, 0.4)
    off = inject(
        tr,
        scenario(
            {
                "target": "joint:wrist",
                "arm": "left",
                "window": window(0.3, 0.4),
                "value": {"offset": 0.2},
            }
        ),
        np.random.default_rng(0),
    )
    dq = off.arms["left"].q - tr.arms["left"].q
    np.testing.assert_allclose(dq[sl, 4], 0.2)
    assert np.abs(np.delete(dq, 4, axis=1)).max() == 0 and np.abs(dq[: sl.start]).max() == 0
    jump = inject(
        tr,
        scenario(
            {
                "target": "joint:shoulder",
                "arm": "left",
                "window": window(0.3, 0.4),
                "value": {"jump": 5.0},
            }
        ),
        np.random.default_rng(0),
    )
    upper = robots.load("raven2_left").upper[0]
    np.testing.assert_allclose(jump.arms["left"].q[sl, 0], upper)  # clipped to the limit
    assert jump.meta["fault_notes"]["clipped"]["left"] == sl.stop - sl.start
    with pytest.raises(ScenarioError, match="faults.0..target: expected a joint of"):
        inject(
            tr,
            scenario(
                {
                    "target": "joint:elbw",
                    "arm": "left",
                    "window": window(0.3, 0.4),
                    "value": {"offset": 0.1},
                }
            ),
            np.random.default_rng(0),
        )


def test_cartesian_offset_moves_the_tool_by_delta_over_sqrt3_per_axis():
    tr = synthetic()
    out = inject(
        tr,
        scenario(
            {
                "target": "cartesian",
                "arm": "left",
                "window": window(0.5, 0.6),
                "value": {"offset": 0.01},
            }
        ),
        np.random.default_rng(0),
    )
    r = robots.load("raven2_left")
    shift = (batch_poses(r, out.arms["left"].q) - batch_poses(r, tr.arms["left"].q))[:, :3, 3]
    sl = idx(tr, 0.5, 0.6)
    np.testing.assert_allclose(shift[sl], 0.01 / np.sqrt(3), atol=2e-6)
    assert np.abs(shift[: sl.start]).max() == 0 and np.abs(shift[sl.stop :]).max() == 0
    assert out.meta["fault_notes"]["ik_failures"] == 0


def test_packet_faults_drop_delay_freeze_noise():
    tr = synthetic()
    sl = idx(tr, 0.2, 0.3)
    q = tr.arms["left"].q
    drop = inject(
        tr, scenario({"target": "drop", "window": window(0.2, 0.3)}), np.random.default_rng(0)
    )
    assert len(drop) == len(tr) - (sl.stop - sl.start)
    assert np.diff(drop.t).max() == pytest.approx((sl.stop - sl.start + 1) / 100.0)
    assert len(drop.gesture) == len(drop)
    delay = inject(
        tr,
        scenario({"target": "delay", "window": window(0.5, 0.6), "delay_ms": 200}),
        np.random.default_rng(0),
    )
    s2 = idx(tr, 0.5, 0.6)
    lagged = delay.arms["left"].q[s2.start + 20 : s2.stop]
    np.testing.assert_array_equal(lagged, q[s2.start : s2.stop - 20])  # 200 ms = 20 samples
    held = delay.arms["left"].q[s2.start : s2.start + 20]  # nothing newer has arrived yet
    np.testing.assert_array_equal(held, np.broadcast_to(q[s2.start - 1], held.shape))
    freeze = inject(
        tr, scenario({"target": "freeze", "window": window(0.5, 0.6)}), np.random.default_rng(0)
    )
    np.testing.assert_array_equal(
        freeze.arms["left"].q[s2], np.broadcast_to(q[s2.start - 1], (s2.stop - s2.start, 6))
    )
    noise = inject(
        tr,
        scenario({"target": "noise", "arm": "right", "window": window(0.0, 1.0), "sigma": 0.01}),
        np.random.default_rng(0),
    )
    d = noise.arms["right"].q - tr.arms["right"].q
    assert 0.009 < d[:, 3].std() < 0.011  # tool roll: far from its limits, nothing clipped
    np.testing.assert_array_equal(noise.arms["left"].q, q)


def test_gesture_window_and_determinism_by_seed():
    tr = synthetic()
    scn = scenario(
        {
            "target": "grasper_angle",
            "arm": "transfer",
            "window": {"at": "G5", "offset_ms": 500, "duration_ms": 1000},
            "value": {"jump": [0.3, 0.9]},
        },
        {"target": "noise", "arm": "left", "window": window(0.1, 0.2), "sigma": 0.001},
    )
    a = inject(tr, scn, np.random.default_rng(7))
    b = inject(tr, scn, np.random.default_rng(7))
    c = inject(tr, scn, np.random.default_rng(8))
    np.testing.assert_array_equal(a.arms["left"].q, b.arms["left"].q)
    np.testing.assert_array_equal(a.arms["left"].jaw, b.arms["left"].jaw)
    assert a.meta["scenario"] == b.meta["scenario"]
    assert not np.array_equal(a.arms["left"].jaw, c.arms["left"].jaw)
    t0, t1 = a.meta["scenario"]["faults"][0]["window_s"]
    assert t0 == pytest.approx(0.5 * 30 + 0.5) and t1 == pytest.approx(t0 + 1.0)


# ---------------------------------------------------------------- consequence model


def _grasper(a: float, b: float, target: float) -> dict:
    return {
        "target": "grasper_angle",
        "arm": "transfer",
        "window": window(a, b),
        "value": {"ramp": target, "theta": 0.001},
    }


def test_consequences_normal_drop_dropoff_wrong_place():
    tr = synthetic()
    assert consequences(tr).events == ()
    rng = np.random.default_rng(0)
    drop = consequences(inject(tr, scenario(_grasper(0.55, 0.70, 1.4)), rng))
    assert [(e.type, e.gesture) for e in drop.events] == [("block-drop", "G5")]
    g5 = tr.gesture == "G5"
    np.testing.assert_array_equal(drop.erroneous, g5)  # the whole gesture is erroneous
    assert np.all(drop.error_onset[g5] == drop.events[0].time)
    assert np.isnan(drop.error_onset[~g5]).all()
    # the jaw crosses the drop threshold (0.2 + 1 rad/s) while carrying
    assert drop.events[0].time == pytest.approx(0.55 * 30 + (drop.drop_threshold - 0.2), abs=0.02)
    dropoff = consequences(inject(tr, scenario(_grasper(0.65, 0.90, 0.5)), rng))
    assert [(e.type, e.gesture) for e in dropoff.events] == [("dropoff failure", "G11")]
    np.testing.assert_array_equal(dropoff.erroneous, tr.gesture == "G11")
    assert consequences(inject(tr, scenario(_grasper(0.55, 0.70, 0.5)), rng)).events == ()
    moved = scenario(
        {
            "target": "cartesian",
            "arm": "left",
            "window": window(0.72, 0.9),
            "value": {"offset": 0.04},
            "direction": [1, 0, 0],
            "frame": "world",
        }
    )
    wrong = consequences(inject(tr, moved, rng))
    assert [e.type for e in wrong.events] == ["wrong-place drop"]
    assert wrong.events[0].detail["distance"] == pytest.approx(0.04, abs=0.002)


def _world_drift(direction: list[float], a: float, b: float, metres: float) -> object:
    return scenario(
        {
            "target": "cartesian",
            "arm": "left",
            "window": window(a, b),
            "value": {"offset": metres},
            "direction": direction,
            "frame": "world",
        }
    )


def test_consequences_table_and_arm_collisions():
    tr, rng = synthetic(), np.random.default_rng(0)
    # the carry runs 30 -> 14 mm above the table: 40 mm down drives the tool into it
    table = consequences(inject(tr, _world_drift([0, 0, -1], 0.55, 0.70, 0.04), rng))
    assert [(e.type, e.gesture) for e in table.events] == [("table collision", "G5")]
    assert table.events[0].detail["height"] < -ConsequenceParams().table_margin
    assert consequences(inject(tr, _world_drift([0, 0, -1], 0.55, 0.70, 0.01), rng)).events == ()
    # the idle right arm's tip 20 mm beside the left one at the grasp: a 20 mm drift touches it
    tips = world_tool_positions(tr)
    right = np.array(tr.meta["bases"]["right"])
    right[:3, 3] += tips["left"][0] + [0.02, 0.0, 0.0] - tips["right"][0]
    tr.meta["bases"]["right"] = right.tolist()
    assert consequences(tr).events == ()
    near = consequences(inject(tr, _world_drift([1, 0, 0], 0.25, 0.40, 0.01), rng))
    assert near.events == ()
    hit = consequences(inject(tr, _world_drift([1, 0, 0], 0.25, 0.40, 0.02), rng))
    assert [(e.type, e.gesture) for e in hit.events] == [("arm collision", "G2")]
    assert hit.events[0].detail["gap"] < ConsequenceParams().arm_clearance


def test_thresholds_vary_per_demo_deterministically():
    tr = synthetic()
    p = ConsequenceParams()
    d = [thresholds({**tr.meta, "trial": k}, p) for k in range(20)]
    assert d[3] == thresholds({**tr.meta, "trial": 3}, p)
    drops = np.array([x[0] for x in d])
    assert drops.std() > 0.01 and np.all(np.abs(drops - p.drop_threshold) <= p.drop_spread)
    assert all(r == pytest.approx(dr + p.release_margin) for dr, r in d)
    labelled = label(tr)
    assert labelled.meta["errors"] == [] and not labelled.erroneous.any()


def test_fault_free_generated_demos_have_no_errors():
    from scenarios.block_transfer import simulate_set

    demos = simulate_set("raven2", 2, 4, seed=3, rate_hz=50.0, progress=False)
    demos += simulate_set("dvrk", 1, 2, seed=3, rate_hz=50.0, progress=False)
    for d in demos:
        out = consequences(d)
        assert out.events == () and out.grasp_time is not None and out.release_time is not None


# ---------------------------------------------------------------- campaign


CAMPAIGN = TINY_CAMPAIGN


def test_campaign_cli_end_to_end(tmp_path, capsys):
    from twin.logs import read_log

    spec = tmp_path / "c.yaml"
    spec.write_text(CAMPAIGN)
    assert main(["campaign", str(spec), "--out", str(tmp_path / "a"), "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "| grasper | either | 4 | 4 (100%) |" in out
    res = json.loads((tmp_path / "a" / "campaign.json").read_text())
    assert [r["error_types"] for r in res["runs"]] == [["block-drop"]] * 2 + [
        ["dropoff failure"]
    ] * 2
    assert res["totals"] == {
        "runs": 4,
        "errors": 4,
        "block-drop": 2,
        "dropoff failure": 2,
        "wrong-place drop": 0,
        "grasp failure": 0,
        "table collision": 0,
        "arm collision": 0,
    }
    log = read_log(tmp_path / "a" / res["runs"][0]["log"])
    assert log.erroneous.any() and log.faults and log.meta["scenario"]["id"] == "drop"
    assert main(["campaign", str(spec), "--out", str(tmp_path / "b"), "--workers", "1"]) == 0
    res1 = json.loads((tmp_path / "b" / "campaign.json").read_text())
    assert res1["runs"] == res["runs"]  # independent of the worker count


def test_campaign_validation_error_exits_2(tmp_path, capsys):
    spec = tmp_path / "c.yaml"
    spec.write_text(CAMPAIGN.replace("theta: 0.001}}\n        -", "theta: -1}}\n        -"))
    assert main(["campaign", str(spec), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "c.yaml: grid[0].product[0][0].value.theta: expected a positive number" in err
