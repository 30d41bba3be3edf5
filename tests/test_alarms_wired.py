"""Issue 12 wired in: the causal labels survive the MCAP round trip and never make a fault-free
prefix a training positive; `twin train` fits the false-alarm-budgeted policy it is asked
for (and older model folders still load); the Monitor stream holds an alarm by hysteresis
and raises at most one event per gesture episode."""

from __future__ import annotations

import json
import math
from collections import Counter

import numpy as np
import pytest

from monitors.alarms.fusion import SETUPS, Fusion
from monitors.alarms.policy import AlarmPolicy, episodes
from monitors.learn.model_folder import load_bundle
from monitors.learn.recording import from_log
from monitors.learn.train import TrainConfig, _fit_detectors, at_model_ticks, train
from monitors.monitor import Monitor, Sample
from robots.errors import InputError
from twin.cli import main


@pytest.fixture(scope="module")
def campaign(small_campaign):
    """A small campaign folder on disk: 4 fault-free demos (demos/) and their faulty runs."""
    return small_campaign


def test_causal_labels_survive_the_mcap_round_trip(campaign):
    root, trajs = campaign
    for name, traj in trajs.items():
        rec = from_log(root / "runs" / f"{name}.mcap")
        assert rec.faulty
        np.testing.assert_array_equal(rec.fault_active, traj.fault_active)
        np.testing.assert_array_equal(rec.unsafe, traj.unsafe)
        if traj.erroneous.any():  # the erroneous gesture began before the fault: a prefix
            first_fault = np.flatnonzero(traj.fault_active)[0]
            assert not rec.unsafe[:first_fault].any()
    demo = from_log(root / "demos" / "S1_T1.mcap")
    assert not demo.faulty and not demo.fault_active.any() and not demo.unsafe.any()


def test_a_fault_free_prefix_is_never_a_training_positive(campaign):
    """Through train's own detector fit: with the masked and the unsafe targets the positives
    the detectors count are exactly the erroneous ticks at or after the causal fault onset;
    the method's labels would count the fault-free prefix too."""
    root, trajs = campaign
    recs = [from_log(root / "runs" / f"{n}.mcap") for n in trajs]
    prefix = sum(int(np.sum(r.erroneous & ~r.unsafe)) for r in recs)
    assert prefix > 0, "the fault must start inside the erroneous gesture"
    cfg = TrainConfig(size="tiny", detector_epochs=1, progress=False)
    bundle = train(recs[:3], recs[3:], cfg)
    ticked = [at_model_ticks(r, bundle.config, _feature_config(bundle)) for r in recs]
    n_prefix = sum(int(np.sum(k.erroneous & ~k.unsafe)) for k in ticked)
    n_causal = sum(int(np.sum(k.erroneous & k.unsafe)) for k in ticked)
    assert n_prefix > 0
    counts = {}
    for mode in ("masked", "unsafe", "method"):
        cfg_m = TrainConfig(size="tiny", detector_epochs=1, progress=False, target_mode=mode)
        det, _ = _fit_detectors(ticked, cfg_m, 2, library=True, baseline=False)
        counts[mode] = sum(h["n_pos"] for h in det.history_.values())
    assert counts["masked"] == counts["unsafe"] == n_causal
    assert counts["method"] == n_causal + n_prefix


def _feature_config(bundle):
    from monitors.context.classifier_inputs import FeatureConfig

    return FeatureConfig.from_dict(bundle.config.features)


def _events(bundle, recs, setup) -> int:
    mon = bundle.monitor(setup)
    return sum(len(mon.run(r).alarms) for r in recs)


def test_twin_train_fits_the_asked_false_alarm_budget(campaign, tmp_path):
    """The CLI path: the policy in monitor.json has the asked rate and, on the fault-free
    validation recordings it was fitted on, raises no more events than the budget allows; a
    larger budget lowers the levels. A folder without policies (before issue 12) still loads
    and alarms by its thresholds."""
    root, _ = campaign
    docs = {}
    for fa in (0.2, 30.0):
        out = tmp_path / f"m{fa:g}"
        args = [str(root), "--out", str(out), "--size", "tiny", "--context-epochs", "2"]
        args += ["--detector-epochs", "1", "--fa-per-min", f"{fa:g}", "--min-alarm-s", "0.05"]
        assert main(["train", *args, "--quiet"]) == 0
        docs[fa] = json.loads((out / "monitor.json").read_text())
        pol = docs[fa]["policies"]["learned"]
        assert pol["fa_per_min"] == fa and pol["min_duration_s"] == 0.05
        assert load_bundle(out).policies["hybrid"].fa_per_min == fa
    lo = docs[0.2]["policies"]["learned"]["thresholds"]
    hi = docs[30.0]["policies"]["learned"]["thresholds"]
    finite = [g for g in lo if lo[g] is not None and hi.get(g) is not None]
    assert finite and all(hi[g] <= lo[g] for g in finite)
    # an older folder: no "policies" key; it loads and fuses with the thresholds
    d = docs[0.2]
    d.pop("policies")
    d["thresholds"] = {"learned": {"G5": 0.5}}
    (tmp_path / "m0.2" / "monitor.json").write_text(json.dumps(d))
    old = load_bundle(tmp_path / "m0.2")
    assert old.policies == {} and old.monitor("learned").fusion.policy is None
    assert old.monitor("learned").fusion.threshold("G5") == 0.5


def test_budget_rule_on_validation_recordings(campaign):
    """The levels fitted for a budget, run through the Monitor on the fault-free validation
    recordings they were fitted on, raise exactly the events the fit counted, never more than
    the budget allows per gesture (rounded up: the quantile interpolates between episodes),
    and a gesture whose score is constant (no detector) never alarms on it."""
    root, _ = campaign
    demos = [from_log(p) for p in sorted((root / "demos").glob("*.mcap"))]
    runs = [from_log(p) for p in sorted((root / "runs").glob("*.mcap"))]
    counts = []
    for fa in (2.0, 60.0):
        # (no refit: the levels were fitted with the gestures of the classifier deployed)
        cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=1, progress=False,
                          refit_context=False)  # fmt: skip
        cfg.fa_per_min = fa
        bundle = train(demos[:2] + runs[:2], demos[2:], cfg, setups=("learned", "non-context"))
        for setup in ("learned", "non-context"):
            rep = bundle.policies[setup].report_
            fitted = sum(v["validation_events"] for g, v in rep.items() if g != "*")
            if setup == "non-context":
                fitted = rep["*"]["validation_events"]
            assert _events(bundle, demos[2:], setup) == fitted
            for v in rep.values():
                assert v["validation_events"] <= math.ceil(v["allowed_events"])
        counts.append(_events(bundle, demos[2:], "learned"))
    assert counts[0] <= counts[1]


def test_monitor_stream_hysteresis_and_one_event_per_episode(campaign):
    """A policy with a low level on the learned score: the alarm, once raised, stays on
    while p_unsafe >= off_ratio x level; each gesture episode raises at most one event, and
    the stream's events are those of the batch fusion."""
    root, trajs = campaign
    recs = [from_log(root / "runs" / f"{n}.mcap") for n in trajs]
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=2, progress=False)
    bundle = train(recs[:3], recs[3:], cfg)
    rec = recs[3]
    p = bundle.monitor("learned").run(rec).p_unsafe
    policy = AlarmPolicy(fa_per_min=1.0, off_ratio=0.5, min_duration_s=0.05)
    level = float(np.quantile(p, 0.6))
    policy.thresholds_ = {"*": level}
    base = bundle.monitor("learned")
    mon = Monitor(base.config, base.envelope, base.classifier, base.prior, base.detectors,
                  Fusion("learned", policy=policy))  # fmt: skip
    st = mon.stream()
    outs = []
    for i in range(len(rec.t)):
        q = {a: rec.traj.arms[a].q[i] for a in rec.traj.arms}
        jaw = {a: rec.traj.arms[a].jaw[i] for a in rec.traj.arms}
        outs.append(st.step(Sample(rec.t[i], q, jaw, gesture_truth=str(rec.gesture[i]))))
    alarm = np.array([o.alarm for o in outs])
    ps = np.array([o.p_unsafe for o in outs])
    g = np.array([o.gesture for o in outs])
    new = np.array([len(o.new_alarms) for o in outs])
    assert alarm.any() and new.sum() >= 1
    for a, b in episodes(g, np.zeros(len(g))):
        assert new[a:b].sum() <= 1  # one event per episode
        for i in range(a + 1, b):  # hysteresis: on stays on until below the off level
            if alarm[i - 1] and ps[i] >= 0.5 * level:
                assert alarm[i]
            if alarm[i] and not alarm[i - 1]:  # raised only on a sustained level
                held = np.flatnonzero(ps[a : i + 1] < level)
                since = a + (held[-1] + 1 if len(held) else 0)
                assert rec.t[i] - rec.t[since] >= 0.05 - 1e-9 and ps[i] >= level
    batch = mon.run(rec)
    assert alarm.tolist() == batch.alarm.tolist()
    assert [a.start for a in st.events] == [a.start for a in batch.alarms]
    assert all(math.isfinite(a.start) for a in batch.alarms)


def test_the_non_context_baseline_is_trained_only_when_its_setup_is_asked(campaign, tmp_path):
    """`twin train` leaves the method's non-context CNN out unless `--setup non-context` asks
    for it; the other parts and every other setup's alarm levels are the same either way,
    and the folder without it refuses that setup in one clear message."""
    root, _ = campaign
    docs = {}
    for name, extra in (("plain", []), ("baseline", ["--setup", "non-context"])):
        out = tmp_path / name
        args = [str(root), "--out", str(out), "--size", "tiny", "--context-epochs", "1"]
        assert main(["train", *args, "--detector-epochs", "1", "--quiet", *extra]) == 0
        docs[name] = json.loads((out / "monitor.json").read_text())
    assert "non_context" not in docs["plain"]["parts"]
    assert "non-context" not in docs["plain"]["setups"]
    assert docs["baseline"]["parts"]["non_context"] == "non_context"
    same = {k: v for k, v in docs["baseline"]["policies"].items() if k != "non-context"}
    assert same == docs["plain"]["policies"]
    with pytest.raises(InputError, match="trained without it"):
        load_bundle(tmp_path / "plain").monitor("non-context")
    assert main(["replay", str(root / "runs" / "S1_T1_fault.mcap"), "--fast", "--quiet",
                 "--models", str(tmp_path / "plain"), "--setup", "non-context"]) == 2  # fmt: skip
    for name, doc in docs.items():  # a folder written before "setups": derived from its parts
        doc.pop("setups")
        (tmp_path / name / "monitor.json").write_text(json.dumps(doc))
    assert "non-context" not in load_bundle(tmp_path / "plain").setups
    assert load_bundle(tmp_path / "baseline").setups == SETUPS


def test_a_subset_of_setups_trains_them_as_all_setups_do(campaign):
    """Training for fewer setups leaves the others' parts out but changes none of theirs:
    the hybrid alone gets the learned thresholds it gets beside every setup (per-tick F1
    thresholds) and the same policy (the budgeted default)."""
    root, trajs = campaign
    runs = [from_log(root / "runs" / f"{n}.mcap") for n in trajs]
    demos = [from_log(p) for p in sorted((root / "demos").glob("*.mcap"))]
    fit, val = runs[:3] + demos[:2], runs[3:] + demos[2:]
    base = dict(size="tiny", context_epochs=1, progress=False, refit_context=False)
    for mode in ("f1", "policy"):
        cfg = TrainConfig(**base, threshold_mode=mode)
        every = train(fit, val, cfg, setups=SETUPS)
        alone = train(fit, val, cfg, setup="hybrid", setups=("hybrid",))
        assert alone.setups == ("hybrid",) and alone.non_context is None
        if mode == "f1":
            assert alone.thresholds["hybrid"] == every.thresholds["hybrid"] != {}
        else:
            assert alone.policies["hybrid"].to_dict() == every.policies["hybrid"].to_dict()


def test_the_hybrid_spends_its_budget_on_the_envelopes_validation_events_first(campaign):
    """Through train(): the hybrid's levels count, per gesture, exactly the envelope events
    the deployed hybrid raises on the fault-free validation recordings; where those alone
    spend the gesture's budget the learned part gets no level there."""
    root, _ = campaign
    demos = [from_log(p) for p in sorted((root / "demos").glob("*.mcap"))]
    runs = [from_log(p) for p in sorted((root / "runs").glob("*.mcap"))]
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=1, progress=False,
                      refit_context=False, fa_per_min=5.0)  # fmt: skip
    bundle = train(demos[:2] + runs[:2], demos[2:], cfg, setups=("hybrid", "envelope"))
    report = bundle.policies["hybrid"].report_
    alarms = [a for r in demos[2:] for a in bundle.monitor("hybrid").run(r).alarms]
    envelope = Counter(a.gesture for a in alarms if a.source == "envelope")
    assert sum(envelope.values()) > 0  # the learned bounds fire on new demonstrations
    for g, row in report.items():
        if g != "*":
            assert row["envelope_events"] == envelope.get(g, 0)
            if row["envelope_events"] >= row["allowed_events"]:
                assert row["threshold"] == math.inf
    assert all(a.source == "envelope" for a in alarms if report[a.gesture]["threshold"] == math.inf)
