"""The whole monitor: streaming equals batch, a grasper fault trips the right rule in the
right gesture, model folders round-trip and bad ones fail clearly."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from monitors.alarms.fusion import SETUPS
from monitors.learn.model_folder import ModelError, check_compatible, load_bundle, save_bundle
from monitors.learn.recording import from_trajectory
from monitors.learn.train import TrainConfig, train
from monitors.monitor import Monitor, Sample, tick_mask
from monitors.ticks import OVERLOAD_S
from monitors.trace import fuse
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import parse_scenario

RATE = 100.0
GRASPER_FAULT = {
    "id": "grasper_g5",
    "faults": [
        {
            "id": "grasper",
            "target": "grasper_angle",
            "arm": "transfer",
            "window": {"at": "G5", "offset_ms": 200, "duration_ms": 2000},
            "value": {"ramp": [1.2, 1.3], "theta": 0.001},
        }
    ],
}


@pytest.fixture(scope="module")
def recordings():
    scn = parse_scenario(GRASPER_FAULT, "test")
    recs = []
    for s, k in ((1, 1), (2, 1), (1, 2), (2, 2)):
        demo = simulate_demo("raven2", s, k, demo_rng(0, s, k), rate_hz=RATE, duration_s=12, seed=0)
        recs.append(from_trajectory(label(demo), f"S{s}_T{k}"))
        faulty = label(inject(demo, scn, np.random.default_rng(k)))
        recs.append(from_trajectory(faulty, f"S{s}_T{k}_fault"))
    return recs


@pytest.fixture(scope="module", params=["shared", "library"])
def bundle(recordings, request):
    """Both detectors: the shared gesture-conditioned one (default) and the method's library."""
    cfg = TrainConfig(
        size="tiny", context_epochs=3, detector_epochs=2, progress=False, detector=request.param
    )
    b = train(recordings[:6], recordings[6:], cfg, setups=SETUPS)
    shared = getattr(b.detectors, "inputs", "window") == "gesture"
    assert shared == (request.param == "shared")
    return b


def samples(rec) -> list[Sample]:
    tr = rec.traj
    return [
        Sample(
            rec.t[i],
            {a: tr.arms[a].q[i] for a in tr.arms},
            {a: tr.arms[a].jaw[i] for a in tr.arms},
            gesture_truth=str(rec.gesture[i]),
        )
        for i in range(len(rec.t))
    ]


def stream(monitor: Monitor, rec) -> list:
    st = monitor.stream()
    tr = rec.traj
    return [
        st.step(
            Sample(
                rec.t[i],
                {a: tr.arms[a].q[i] for a in tr.arms},
                {a: tr.arms[a].jaw[i] for a in tr.arms},
                gesture_truth=str(rec.gesture[i]),
            )
        )
        for i in range(len(rec.t))
    ]


def test_tick_mask_follows_the_model_clock():
    t = np.arange(0, 0.1, 0.001)
    assert np.flatnonzero(tick_mask(t, 50.0)).tolist() == [0, 20, 40, 60, 80]
    jittered = np.array([0.0, 0.009, 0.0201, 0.031, 0.039, 0.041])
    assert tick_mask(jittered, 50.0).tolist() == [True, False, True, False, False, True]


@pytest.mark.parametrize("setup", SETUPS)
def test_streaming_equals_trace_and_fuse(bundle, recordings, setup):
    """The one streaming == batch test, every stage: ticks, posteriors, gestures, p_unsafe,
    envelope verdicts, alarms and alarm events; `bundle.trace` once + `fuse` per setup."""
    rec = recordings[7]
    tr = bundle.trace(rec)  # every setup's stages, computed once
    run = fuse(tr, setup, fusion=bundle.fusion(setup))
    outs = stream(bundle.monitor(setup), rec)
    assert [o.tick for o in outs] == run.tick.tolist()
    for arm, k in tr.kin.arms.items():  # the twin: streamed FK == the batch kinematics, bits
        np.testing.assert_array_equal(np.stack([o.kin[arm] for o in outs]), k)
    np.testing.assert_allclose(
        np.stack([o.posterior for o in outs if o.tick]), tr.posterior, atol=1e-5
    )
    assert [o.gesture for o in outs] == run.gesture.tolist()
    np.testing.assert_allclose([o.p_unsafe for o in outs], run.p_unsafe, atol=1e-5)
    assert [bool(o.violations) for o in outs] == run.envelope.tolist()
    if setup in ("envelope", "hybrid", "perfect-boundaries"):
        assert run.envelope.any(), "the fault should violate a rule"
        src = "truth" if setup == "perfect-boundaries" else "estimated"
        first = [o.violations[0].explanation if o.violations else None for o in outs]
        assert first == tr.violations(src)
    assert [o.alarm for o in outs] == run.alarm.tolist()
    streamed = [a.to_dict() for o in outs for a in o.new_alarms]
    batch = [a.to_dict() for a in run.alarms]
    np.testing.assert_allclose(
        [a.pop("score") for a in streamed], [a.pop("score") for a in batch], atol=1e-5
    )
    assert streamed == batch
    assert run.alarms == bundle.monitor(setup).run(rec).alarms  # Monitor.run: the same path


def test_two_streams_of_one_bundle_are_independent(bundle, recordings):
    """Two streams of one monitor stepped alternately give what each gives alone."""
    monitor = bundle.monitor("hybrid")
    a_rec, b_rec = recordings[7], recordings[2]
    alone_a, alone_b = stream(monitor, a_rec), stream(monitor, b_rec)
    sa, sb = monitor.stream(), bundle.monitor("hybrid").stream()
    both_a, both_b = [], []
    for x, y in zip(samples(a_rec), samples(b_rec), strict=False):
        both_a.append(sa.step(x))
        both_b.append(sb.step(y))
    for alone, both in ((alone_a, both_a), (alone_b, both_b)):
        n = len(both)
        assert [o.gesture for o in both] == [o.gesture for o in alone[:n]]
        assert [o.p_unsafe for o in both] == [o.p_unsafe for o in alone[:n]]
        assert [o.alarm for o in both] == [o.alarm for o in alone[:n]]
        assert [len(o.violations) for o in both] == [len(o.violations) for o in alone[:n]]


def test_grasper_fault_trips_the_grasper_rule_in_the_carrying_gesture(bundle, recordings):
    monitor = bundle.monitor("perfect-boundaries")
    faulty, clean = recordings[7], recordings[6]
    arm = faulty.meta["transfer_arm"]
    outs = stream(monitor, faulty)
    hits = [
        (o.t, o.gesture)
        for o in outs
        for v in o.violations
        if v.rule == "gesture_grasper" and v.arm == arm
    ]
    assert hits, "the grasper fault did not trip gesture_grasper"
    fault_start = faulty.t[np.flatnonzero(faulty.traj.fault != "")[0]]
    assert hits[0][1] == "G5" and hits[0][0] >= fault_start
    onset = np.nanmin(faulty.error_onset)
    assert hits[0][0] < onset, "the rule should fire before the block drops"
    clean_hits = [v for o in stream(monitor, clean) for v in o.violations]
    assert not [v for v in clean_hits if v.rule == "gesture_grasper"]


def test_model_folder_round_trip(bundle, recordings, tmp_path):
    save_bundle(bundle, tmp_path / "m")
    loaded = load_bundle(tmp_path / "m")
    a, b = bundle.monitor("hybrid").run(recordings[7]), loaded.monitor("hybrid").run(recordings[7])
    np.testing.assert_array_equal(a.gesture, b.gesture)
    np.testing.assert_allclose(a.p_unsafe, b.p_unsafe, atol=1e-6)
    np.testing.assert_array_equal(a.alarm, b.alarm)
    assert Monitor.load(tmp_path / "m", "envelope").config.setup == "envelope"


def test_bad_model_folders_fail_clearly(bundle, recordings, tmp_path):
    with pytest.raises(ModelError, match="not a model folder"):
        load_bundle(tmp_path)
    folder = tmp_path / "m"
    save_bundle(bundle, folder)
    doc = json.loads((folder / "monitor.json").read_text())
    (folder / "monitor.json").write_text(json.dumps({**doc, "version": 99}))
    with pytest.raises(ModelError, match="version 99"):
        load_bundle(folder)
    (folder / "monitor.json").write_text("{broken")
    with pytest.raises(ModelError, match="not valid JSON"):
        load_bundle(folder)
    (folder / "monitor.json").write_text(json.dumps(doc))
    (folder / "classifier.pt").write_bytes(b"not a tensor file")
    with pytest.raises(ModelError, match="damaged"):
        load_bundle(folder)


def test_mismatched_data_is_refused(bundle, recordings):
    rec = recordings[0]
    check_compatible(bundle.config, rec)
    psm = type(bundle.config)(
        **{**bundle.config.to_dict(), "robots": {"left": "dvrk_psm", "right": "dvrk_psm"}}
    )
    with pytest.raises(ModelError, match="trained for robots"):
        check_compatible(psm, rec)
    fast = type(bundle.config)(**{**bundle.config.to_dict(), "input_rate_hz": 1000.0})
    with pytest.raises(ModelError, match="1000 Hz input"):
        check_compatible(fast, rec)
    few = type(bundle.config)(**{**bundle.config.to_dict(), "gestures": ("G2",)})
    with pytest.raises(ModelError, match="does not know"):
        check_compatible(few, rec)


def test_retraining_into_a_folder_drops_stale_onnx_files(bundle, recordings, tmp_path):
    folder = tmp_path / "m"
    save_bundle(bundle, folder, onnx=True)
    assert list(folder.glob("*.onnx"))
    save_bundle(bundle, folder)  # retrained without --onnx: old graphs must not be used
    assert not list(folder.glob("*.onnx"))
    fast = load_bundle(folder, backend="fast").monitor("hybrid").run(recordings[7])
    ref = bundle.monitor("hybrid").run(recordings[7])
    np.testing.assert_allclose(fast.p_unsafe, ref.p_unsafe, atol=1e-5)


@pytest.mark.parametrize("setup", ["hybrid", "perfect-boundaries", "non-context"])
def test_spread_ticks_equal_the_trace_with_the_same_handover(bundle, recordings, setup):
    """Ticks spread over the samples after them (the TCN in pieces, backend fast), results
    handed over 3 samples later: the stream gives what `Monitor.run(rec, handover=3)` gives,
    sample by sample, and the model outputs arrive exactly 3 samples after their tick."""
    rec, d = recordings[7], 3
    monitor = bundle.monitor(setup)
    st = monitor.stream("fast", handover=d)
    outs = [st.step(s) for s in samples(rec)]
    run = monitor.run(rec, handover=d)
    model_ticks = np.flatnonzero([o.model_tick for o in outs])
    np.testing.assert_array_equal(model_ticks, np.flatnonzero(tick_mask(rec.t, RATE / 5)))
    handed = np.flatnonzero([o.tick for o in outs])
    np.testing.assert_array_equal(handed, model_ticks[model_ticks + d < len(outs)] + d)
    assert [o.tick for o in outs] == run.tick.tolist()
    assert outs[0].gesture == "" or setup == "perfect-boundaries"
    assert [o.gesture for o in outs] == run.gesture.tolist()
    np.testing.assert_allclose([o.p_unsafe for o in outs], run.p_unsafe, atol=1e-5)
    np.testing.assert_allclose(
        np.stack([o.posterior for o in outs if o.tick]), run.posterior, atol=1e-5
    )
    assert [bool(o.violations) for o in outs] == run.envelope.tolist()
    assert [o.alarm for o in outs] == run.alarm.tolist()
    assert [(a.start, a.source) for o in outs for a in o.new_alarms] == [
        (a.start, a.source) for a in run.alarms
    ]
    assert st.tick_stats()["ticks_skipped"] == 0
    assert st.tick_stats()["ticks_run"] == len(model_ticks)


class SlowClassifier:
    """A fake gesture model whose every step takes `delay_s` longer than the real one's."""

    def __init__(self, real, delay_s: float) -> None:
        self.real, self.delay_s, self.classes_ = real, delay_s, real.classes_

    def stream(self, backend: str = "torch"):
        return SlowStream(self.real.stream(backend), self.delay_s)


class SlowStream:
    def __init__(self, real, delay_s: float) -> None:
        self.real, self.delay_s = real, delay_s

    def step(self, x):
        time.sleep(self.delay_s)
        return self.real.step(x)


def test_model_ticks_are_skipped_under_overload_and_the_envelope_runs_on(bundle, recordings):
    """A model slower than real time (a tick takes 1.5 model periods) on samples given at
    once: the stream falls behind its input's clock, skips ticks (counted) and catches up;
    the envelope decides every sample as a stream of a fast model does (the true gestures
    of perfect boundaries: its verdicts do not depend on the model)."""
    rec = recordings[7]
    m = bundle.monitor("perfect-boundaries")
    period = 1.0 / m.config.model_rate_hz
    slow = Monitor(m.config, m.envelope, SlowClassifier(m.classifier, 1.5 * period), m.prior,
                   m.detectors, m.fusion)  # fmt: skip
    ss = samples(rec)
    first = next(i for i, o in enumerate(stream(m, rec)) if o.violations)
    ss = ss[max(0, first - 50) : first + 100]  # 1.5 s around the fault's first violation
    ref_st, slow_st = m.stream(), slow.stream(overload_s=OVERLOAD_S)
    ref_outs, slow_outs = [ref_st.step(s) for s in ss], [slow_st.step(s) for s in ss]
    assert len(slow_outs) == len(ss)
    assert [len(o.violations) for o in slow_outs] == [len(o.violations) for o in ref_outs]
    assert any(o.violations for o in slow_outs), "the window should hold the fault"
    stats = slow_st.tick_stats()
    n_ticks = sum(o.model_tick for o in slow_outs)
    assert stats["ticks_skipped"] > 0 and stats["ticks_run"] > 0
    assert stats["ticks_run"] + stats["ticks_skipped"] == n_ticks
    assert sum(o.tick for o in slow_outs) == stats["ticks_run"]  # a skipped tick hands over nothing
    assert stats["max_behind_ms"] > 1e3 * 0.02
    assert ref_st.tick_stats()["ticks_skipped"] == 0


class _Sink:
    def __init__(self) -> None:
        self.items: list[dict] = []

    def publish(self, obj: dict) -> None:
        self.items.append(obj)


class _Burst:
    """A live subscriber that hands the loop every sample at once (a batch arriving after a
    hiccup), then asks the loop to stop: `twin.ros.ros2_client.CrtkSubscriber`'s methods."""

    def __init__(self, paired: list, stop) -> None:
        self.paired, self.stop = paired, stop
        self.live: set = set()
        self.topics = {("left", "js"): "/ravenstate"}
        self.received = len(paired)
        self.dropped = 0
        self.bad: dict = {}

    def warm(self) -> None:
        pass

    def start(self) -> None:
        pass

    def wait(self, timeout_s: float) -> None:
        pass

    def take(self) -> list:
        now, batch, self.paired = time.perf_counter(), self.paired, []
        self.stop.set()
        return [replace(p, recv=now) for p in batch]

    def pending(self) -> bool:
        return False

    def arrival(self, arm, kind):
        return None


def test_a_live_loop_behind_its_input_skips_ticks_and_says_so(bundle, recordings):
    """`twin monitor`'s loop with a model whose tick takes longer than OVERLOAD_S, on 1.5 s
    of samples that arrive at once: the envelope decides every sample, the ticks whose
    sample has waited > OVERLOAD_S since it arrived are skipped, and the status, the
    summary and its printed lines count them."""
    import threading

    from twin.ros.ros2_client import Paired
    from viz.loops.live_loop import LiveMonitor, LiveSource, live_summary, summary_lines

    rec = recordings[7]
    m = bundle.monitor("envelope")  # the envelope with the estimated gesture's bounds
    slow = Monitor(m.config, m.envelope, SlowClassifier(m.classifier, OVERLOAD_S + 0.005),
                   m.prior, m.detectors, m.fusion)  # fmt: skip
    tr, n = rec.traj, 150
    paired = [
        Paired(
            int(round(rec.t[i] * 1e9)) + 10**9,
            {a: tr.arms[a].q[i] for a in tr.arms},
            {a: float(tr.arms[a].jaw[i]) for a in tr.arms},
            {a: True for a in tr.arms},
            {a: None for a in tr.arms},
            {a: None for a in tr.arms},
            0.0,
        )
        for i in range(n)
    ]
    src = LiveSource(Path("live"), dict(m.config.robots), tuple(tr.arms), RATE)
    stop, sink = threading.Event(), _Sink()
    loop = LiveMonitor(slow, _Burst(paired, stop), _Sink(), sink, src)
    loop.run(stop)
    summary, status = live_summary(loop, 1.0), sink.items
    assert loop.stats.samples == n == summary["samples"]  # every sample decided
    assert len(loop.stats.latency_us) == n
    ticks = summary["ticks"]
    n_ticks = int(tick_mask(rec.t[:n], m.config.model_rate_hz).sum())
    assert ticks["ticks_skipped"] > 0 and ticks["ticks_run"] > 0
    assert ticks["ticks_run"] + ticks["ticks_skipped"] == n_ticks
    assert status[0]["state"] == "ready" and status[0]["ticks_skipped"] == 0
    assert status[-1]["state"] == "stopped"
    assert status[-1]["ticks_skipped"] == ticks["ticks_skipped"]
    assert status[-1]["ticks_run"] == ticks["ticks_run"]
    text = "\n".join(summary_lines(summary))
    assert f"{ticks['ticks_skipped']} skipped" in text and "every sample" in text


def test_a_warm_live_loop_with_models_compiles_nothing_at_its_first_samples(bundle, recordings):
    """After the live loop's warm-up (status `ready`) on the live backend ("fast"), the loop's
    own stream runs its first samples and model ticks without compiling a numba kernel:
    the first sample costs what later ones do."""
    import importlib
    import threading

    from numba.core.registry import CPUDispatcher

    from viz.loops.live_loop import LiveMonitor, LiveSource

    names = ("monitors.envelope.kernel", "monitors.context.nets", "monitors.context.duration",
             "monitors.context.classifier_inputs", "monitors.detect.detector_inputs",
             "monitors.context.calibration", "twin.fk_kernel")  # fmt: skip
    kernels = [
        f
        for n in names
        for f in vars(importlib.import_module(n)).values()
        if isinstance(f, CPUDispatcher)
    ]
    m = bundle.monitor("hybrid")
    fast = Monitor(m.config, m.envelope, m.classifier, m.prior, m.detectors, m.fusion, "fast")
    src = LiveSource(Path("live"), dict(m.config.robots), tuple(m.config.robots), RATE)
    status = _Sink()
    loop = LiveMonitor(fast, _Burst([], threading.Event()), _Sink(), status, src)
    loop.warm()
    assert status.items[-1]["state"] == "ready"
    before = {id(k): len(k.signatures) for k in kernels}
    outs = [loop.stream.step(s) for s in samples(recordings[7])[:40]]
    assert sum(o.model_tick for o in outs) >= 4
    assert {id(k): len(k.signatures) for k in kernels} == before
