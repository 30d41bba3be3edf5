"""`twin bench` end to end on a short log with tiny models: the JSON has every key and sane
values (speed targets live in the benchmark itself, not here)."""

from __future__ import annotations

import json
import math

import pytest

from monitors.learn.model_folder import load_bundle, save_bundle
from twin.cli import main
from twin.cli.bench import bench_log
from twin.cli.bench_report import summary_keys
from twin.cli.bench_stages import BenchOptions, samples_of, stats, time_calls, train_models

STAT_KEYS = {"p50", "p99", "max"}


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    argv = ["bench", "--quick", "--size", "tiny", "--duration", "10", "--samples", "300",
            "--baseline-samples", "150", "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    return json.loads(out.read_text())


def test_json_has_every_key(result):
    for key in summary_keys():
        assert key in result, key
    for key in ("twin_step_us", "envelope_step_us", "context_tick_us", "detector_tick_us",
                "monitor_step_us", "paper_baseline_step_us"):  # fmt: skip
        assert STAT_KEYS <= set(result[key]), key
    assert {"cpu", "logical_cores", "load_avg_1_5_15"} <= set(result["machine"])


def test_values_are_consistent(result):
    for key in ("twin_step_us", "envelope_step_us", "context_tick_us", "monitor_step_us"):
        s = result[key]
        assert 0 < s["p50"] <= s["p99"] <= s["max"], key
    assert result["twin_step_us"]["n"] == 300
    assert result["monitor_step_us"]["n"] == 10_001  # every sample of the 10 s 1 kHz log
    assert result["paper_baseline_step_us"]["n"] == 150
    # the learned parts tick at 20 Hz on the 1 kHz input; the published pipeline on every sample
    detail = result["monitor_step_detail"]
    assert detail["model_tick_fraction"] == pytest.approx(0.02, abs=0.001)
    # each tick's work spread over the samples up to its hand-over (monitors.ticks)
    assert detail["handover_samples"] > 0
    spread = detail["model_tick_fraction"] * (detail["handover_samples"] + 1)
    assert detail["tick_fraction"] == pytest.approx(spread, abs=0.002)
    assert result["paper_baseline_detail"]["tick_fraction"] == 1.0
    assert result["paper_baseline_detail"]["detector_ran_fraction"] == 1.0  # a CNN every sample
    ratio = result["paper_baseline_step_us"]["p99"] / result["monitor_step_us"]["p99"]
    assert result["ratio_p99"] == pytest.approx(ratio, rel=0.01)
    assert result["offline_x_realtime"] > 0 and result["replay_x_realtime"] > 0
    assert result["replay"]["output_bytes"] > 0
    targets = {"monitor_step_p99_us", "monitor_step_p50_us", "monitor_step_max_tick_cpu_us",
               "ratio_p99", "offline_x_realtime", "replay_x_realtime"}  # fmt: skip
    assert targets <= set(result["targets"])
    for key in ("monitor_step_us", "monitor_step_cpu_us", "paper_baseline_step_us"):
        s = result[key]  # the slowest model-tick sample is one of the samples
        assert 0 < s["max_tick"] <= s["max"], key
    assert "duration prior" in result["labels"]["context_tick_us"]


def test_fast_backend_steps_like_torch(tmp_path):
    """The bench's backend ("fast": numpy TCN step, onnxruntime detectors) changes speed only:
    the same gestures, p_unsafe (to float32 rounding) and alarms as eager torch."""
    faulty, clean = bench_log(10.0, 0)
    opts = BenchOptions(size="tiny", context_epochs=2, detector_epochs=1)
    save_bundle(train_models([faulty, clean], opts), tmp_path, onnx=True)
    outs = {}
    for backend in ("torch", "fast"):
        ms = load_bundle(tmp_path, backend).monitor("hybrid").stream()
        outs[backend] = [ms.step(s) for s in samples_of(faulty, 5000)]
    t, f = outs["torch"], outs["fast"]
    assert [o.gesture for o in t] == [o.gesture for o in f]
    assert [o.alarm for o in t] == [o.alarm for o in f]
    assert max(abs(a.p_unsafe - b.p_unsafe) for a, b in zip(t, f, strict=True)) < 1e-5
    assert len({o.gesture for o in t}) > 1  # the classifier does switch gestures
    assert any(0 < o.p_unsafe < 1 for o in t)  # and a detector network did run


def test_bad_duration_is_a_user_error(capsys):
    assert main(["bench", "--duration", "3"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_stats_and_timer():
    s = stats([1.0, 2.0, 3.0, 100.0])
    assert s["p50"] == 2.5 and s["max"] == 100.0 and s["n"] == 4
    assert math.isnan(stats([])["p99"])
    calls = []
    wall, cpu = time_calls(lambda x: calls.append(x), [(1,), (2,), (3,)])
    assert calls == [1, 2, 3] and len(wall) == len(cpu) == 3 and (wall >= 0).all()
