"""The measurements of `twin bench`: latency per input sample and throughput of the monitor.

On one core (torch and onnxruntime at one thread) and one joint-level recording (the CLI
simulates a 60 s two-arm 1 kHz Block Transfer log with a grasper fault), this measures:

- per input sample, wall-clock median / p99 / max µs (and the same on-CPU, which leaves out
  the time other processes held the core): the twin step (all arms), the envelope step, a
  context tick (features -> classifier -> gesture prior), a detector tick (the shared
  detector's gesture features and model, or a per-gesture CNN's window), and the whole
  `MonitorStream.step` at the input rate with the learned parts at their model rate — a model
  tick's cost lands in the sample where it happens, and `max_tick` is the slowest of those;
- `MonitorStream.step` with the backends "onnx" and eager torch for comparison, and the same
  pipeline built with the published architecture (stacked LSTM
  512 -> 96 + dense 64 evaluated on every input sample, CNN 512 -> 128 detector, eager torch),
  in the same run, and the ratio of the p99s;
- offline `Monitor.run` throughput and replay throughput with MCAP output (× real time).

Inputs are built before each timed loop and frozen out of the garbage collector's reach
(`gc.freeze`): they are the benchmark's, not the monitor's. Each loop runs a warm-up first
(the first onnxruntime call of a session is slow), then resets the stream.
"""

from __future__ import annotations

import gc
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime
import torch

from monitors.alarms.fusion import SETUPS, Fusion
from monitors.context.classifier import LSTMGestureClassifier
from monitors.context.classifier_inputs import FeatureConfig
from monitors.context.markov import MarkovPrior
from monitors.context.priors import prior_kind
from monitors.detect.baseline_cnn import ErrorDetectors
from monitors.learn.model_folder import load_bundle, save_bundle
from monitors.learn.recording import Recording
from monitors.learn.train import MonitorBundle, TrainConfig, at_model_ticks, train
from monitors.monitor import Monitor, MonitorConfig, Sample, classifier_name
from robots.errors import InputError
from twin.cli.bench_report import check_targets
from twin.fk import batch_poses
from twin.kinematics import Twin
from twin.logs import read_log, write_trajectory

PAPER = {"lstm": (512, 96), "dense": 64, "conv": (512, 128), "det_dense": (32, 16)}


@dataclass
class BenchOptions:
    """How much to measure. `samples`: timed samples per stage (the monitor step always runs
    over the whole recording); `baseline_samples`: samples of the published pipeline."""

    samples: int = 10_000
    baseline_samples: int = 10_000
    warmup: int = 300
    offline_repeats: int = 3
    size: str = "full"
    context_epochs: int = 2
    detector_epochs: int = 2
    seed: int = 0
    progress: bool = True
    threads: int = 1


# ---- timing ------------------------------------------------------------------------------


def stats(us: np.ndarray) -> dict[str, float]:
    """p50 / p99 / max / mean µs and the sample count."""
    us = np.asarray(us, dtype=float)
    if not len(us):
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "mean": math.nan, "n": 0}
    p50, p99 = np.percentile(us, [50, 99])
    return {
        "p50": round(float(p50), 1),
        "p99": round(float(p99), 1),
        "max": round(float(us.max()), 1),
        "mean": round(float(us.mean()), 1),
        "n": int(len(us)),
    }


def time_calls(fn: Callable[..., Any], args: Sequence[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and on-CPU µs of `fn(*a)` for each a (the inputs exist before timing)."""
    n = len(args)
    wall, cpu = np.empty(n), np.empty(n)
    pc, tt = time.perf_counter_ns, time.thread_time_ns
    gc.collect()
    gc.freeze()  # the prepared inputs are not the monitor's: keep them out of GC passes
    try:
        for i, a in enumerate(args):
            c0 = tt()
            t0 = pc()
            fn(*a)
            t1 = pc()
            c1 = tt()
            wall[i] = t1 - t0
            cpu[i] = c1 - c0
    finally:
        gc.unfreeze()
    return wall / 1e3, cpu / 1e3


def _record(out: dict, key: str, wall: np.ndarray, cpu: np.ndarray) -> None:
    out[key] = stats(wall)
    out[key.replace("_us", "_cpu_us")] = stats(cpu)


# ---- inputs ------------------------------------------------------------------------------


def samples_of(rec: Recording, n: int | None = None, start: int = 0) -> list[Sample]:
    """The recording's joint samples as `MonitorStream.step` inputs (true gestures attached)."""
    traj = rec.traj
    if traj is None:
        raise InputError(f"{rec.name}: the bench needs a joint-level recording")
    stop = len(traj.t) if n is None else min(len(traj.t), start + n)
    arms = list(traj.arms)
    q = {a: traj.arms[a].q for a in arms}
    jaw = {a: traj.arms[a].jaw.tolist() for a in arms}
    t, g = traj.t.tolist(), [str(x) for x in rec.gesture]
    return [
        Sample(t[i], {a: q[a][i] for a in arms}, {a: jaw[a][i] for a in arms}, gesture_truth=g[i])
        for i in range(start, stop)
    ]


def _cycle(seq: Sequence, n: int) -> list:
    """n items of seq, repeated from its start when it is shorter (latency is per call)."""
    return [seq[i % len(seq)] for i in range(n)]


# ---- the stages --------------------------------------------------------------------------


def bench_twin(rec: Recording, n: int, warmup: int) -> tuple[np.ndarray, np.ndarray]:
    twin = Twin(rec.robots)
    ss = samples_of(rec, n)
    args = [(s.t, s.q, s.jaw) for s in ss]
    warm = twin.stream()
    for a in args[:warmup]:
        warm.step(*a)
    return time_calls(twin.stream().step, args)


def bench_envelope(m: Monitor, rec: Recording, n: int, warmup: int):
    env = m.envelope
    ss = samples_of(rec, n)
    K = {a: np.asarray(rec.kin.arms[a]) for a in rec.kin.arms}
    args = [(s.t, {a: K[a][i] for a in K}, s.q, s.jaw, s.gesture_truth or None) for i, s in
            enumerate(ss)]  # fmt: skip
    warm = env.stream()
    for a in args[:warmup]:
        warm.step(*a)
    return time_calls(env.stream().step, args)


def bench_context_tick(m: Monitor, rec: Recording, n: int, warmup: int):
    """The context part of a model tick, on n consecutive input samples (the cost of a tick
    does not depend on the spacing of its inputs)."""
    ss = _cycle(samples_of(rec, n), n)
    K = {a: np.asarray(rec.kin.arms[a]) for a in rec.kin.arms}
    N = len(rec.t)
    args = [(s, {a: K[a][i % N] for a in K}) for i, s in enumerate(ss)]
    warm = m.stream()
    for a in args[:warmup]:
        warm.context_tick(*a)
    return time_calls(m.stream().context_tick, args)


def bench_detector_tick(bundle: MonitorBundle, rec: Recording, n: int, warmup: int):
    """A detector tick that always runs a model: the perfect-boundaries monitor, given a
    gesture that has one (the shared detector has every trained gesture; a per-gesture
    library scores the others with a constant)."""
    det = bundle.detectors
    if det is None or not det.models_:
        return None
    m = bundle.monitor("perfect-boundaries")
    gesture = sorted(det.models_)[0]
    ss = _cycle(samples_of(rec, n), n)
    K = {a: np.asarray(rec.kin.arms[a]) for a in rec.kin.arms}
    N = len(rec.t)
    args = [
        (Sample(s.t, s.q, s.jaw, gesture_truth=gesture), {a: K[a][i % N] for a in K})
        for i, s in enumerate(ss)
    ]
    warm = m.stream()
    for a in args[:warmup]:
        warm.detector_tick(*a)
    return time_calls(m.stream().detector_tick, args)


def bench_monitor_step(m: Monitor, rec: Recording, n: int | None, warmup: int) -> dict[str, Any]:
    """`MonitorStream.step` over the recording (n samples, None = all) at its input rate."""
    ss = samples_of(rec, n)
    warm = m.stream()
    for s in ss[:warmup]:
        warm.step(s)
    ms = m.stream()
    ticks: list[bool] = []
    gestures: list[str] = []

    def step(s: Sample) -> None:
        out = ms.step(s)
        ticks.append(out.model_tick)
        gestures.append(out.gesture)

    wall, cpu = time_calls(step, [(s,) for s in ss])
    model_tick = np.array(ticks)
    tick = tick_work(model_tick, ms.ticks.handover)
    det = m.detectors if m.uses_detectors else None
    detector_ran = []
    if det is not None:  # which ticks ran a network (the others score a constant)
        n_ticks = int(model_tick.sum())
        keys = np.array(gestures)[model_tick] if det.context else np.full(n_ticks, "*")
        detector_ran = [str(g) in det.models_ for g in keys]
    res: dict[str, Any] = {}
    _record(res, "step_us", wall, cpu)
    for key, us in (("step_us", wall), ("step_cpu_us", cpu)):  # the slowest model-tick sample
        res[key]["max_tick"] = round(float(us[tick].max()), 1) if tick.any() else math.nan
    res["tick_us"] = stats(wall[tick])
    res["tick_cpu_us"] = stats(cpu[tick])
    res["no_tick_us"] = stats(wall[~tick])
    res["tick_fraction"] = round(float(tick.mean()), 4)  # samples that carry tick work
    res["model_tick_fraction"] = round(float(model_tick.mean()), 4)
    res["handover_samples"] = ms.ticks.handover
    res["handover_ms"] = round(1e3 * ms.ticks.handover / rec.rate_hz, 3)
    res["detector_ran_fraction"] = round(float(np.mean(detector_ran)), 4) if detector_ran else 0.0
    return res


def tick_work(model_tick: np.ndarray, handover: int) -> np.ndarray:
    """The samples that carry a model tick's work: its own and the `handover` after it (the
    pieces run at their ends; the hand-over sample finishes any left: monitors.ticks)."""
    work = model_tick.copy()
    for k in range(1, handover + 1):
        work[k:] |= model_tick[:-k]
    return work


def bench_offline(m: Monitor, rec: Recording, repeats: int) -> dict[str, float]:
    """`Monitor.run` over the whole recording; the median of `repeats` runs."""
    m.run(rec)  # warm-up
    secs = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        m.run(rec)
        secs.append(time.perf_counter() - t0)
    s = float(np.median(secs))
    duration = float(rec.t[-1] - rec.t[0]) + 1.0 / rec.rate_hz
    return {
        "seconds": round(s, 4),
        "samples_per_s": round(len(rec.t) / s, 1),
        "x_realtime": round(duration / s, 1),
    }


# ---- replay --------------------------------------------------------------------------------


def bench_replay(rec: Recording, folder: Path, models: Path, replay: Callable) -> dict[str, Any]:
    """Replay throughput (× real time) of the recording's MCAP log, with MCAP output, by
    `replay(log_in, models, log_out)`: the project's replay, wired in by the command."""
    log_in, log_out = folder / "bench_in.mcap", folder / "bench_out.mcap"
    write_trajectory(log_in, rec.traj)
    duration = float(rec.t[-1] - rec.t[0]) + 1.0 / rec.rate_hz
    t0, c0 = time.perf_counter(), time.process_time()
    replay(log_in, models, log_out)
    s, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "seconds": round(s, 3),
        "x_realtime": round(duration / s, 1),
        "cpu_s": round(cpu, 3),  # all threads (the output's writer thread too): load-proof
        "output_bytes": log_out.stat().st_size if log_out.exists() else 0,
        "how": getattr(replay, "how", f"{replay.__module__}.{replay.__qualname__}"),
    }


def replay_parts(m: Monitor, rec: Recording, folder: Path) -> dict[str, float]:
    """Seconds of the pieces a replay is made of, each done in one batch call on the whole
    log: reading it, `Monitor.run`, writing the joint states, and writing them with a tool
    pose per arm and sample (what the replay output carries). Shows where a batch `--fast`
    path would stand."""
    traj = rec.traj
    poses = {a: batch_poses(m.twin.robots[a], traj.arms[a].q) for a in traj.arms}
    out = {}
    for name, call in (
        ("read_log_s", lambda: read_log(folder / "bench_in.mcap")),
        ("monitor_run_s", lambda: m.run(rec)),
        ("write_joints_s", lambda: write_trajectory(folder / "parts1.mcap", traj)),
        ("write_joints_tool_poses_s",
         lambda: write_trajectory(folder / "parts2.mcap", traj, tool_poses=poses)),
    ):  # fmt: skip
        t0 = time.perf_counter()
        call()
        out[name] = round(time.perf_counter() - t0, 3)
    return out


# ---- the published architecture --------------------------------------------------------------


def paper_monitor(bundle: MonitorBundle, recs: Sequence[Recording], seed: int = 0) -> Monitor:
    """The same pipeline (twin, envelope, Markov filter, fusion) with the published learned
    parts: LSTM 512 -> 96 + dense 64 on every input sample and a CNN 512 -> 128 detector, in
    eager torch. The detector is one CNN for all gestures (`context=False`, the same network)
    so that it runs on every sample, as the published per-gesture library does on data where
    every gesture has errors (on the bench's log only the faulted gesture has a detector).
    Trained for one epoch on the model-rate ticks: latency does not depend on how well."""
    cfg = bundle.config
    fcfg = FeatureConfig.from_dict(cfg.features)
    ticked = [at_model_ticks(r, cfg, fcfg) for r in recs]
    clf = LSTMGestureClassifier(hidden=PAPER["lstm"], dense=PAPER["dense"], epochs=1, seed=seed)
    clf.fit([k.x_context for k in ticked], [k.gesture for k in ticked])
    rate = cfg.input_rate_hz  # evaluated on every input sample
    prior = MarkovPrior(model_rate_hz=rate).fit(
        [k.gesture for k in ticked], cfg.model_rate_hz, clf.classes_
    )
    window = bundle.detectors.window if bundle.detectors is not None else 10
    det = None
    if any(k.erroneous.any() for k in ticked):
        det = ErrorDetectors(
            window=window, conv=PAPER["conv"], dense=PAPER["det_dense"], context=False,
            epochs=1, seed=seed,
        ).fit([k.x_detect for k in ticked], [k.erroneous for k in ticked],
              [k.gesture for k in ticked])  # fmt: skip
    mcfg = MonitorConfig(**{**cfg.to_dict(), "setup": "hybrid", "model_rate_hz": rate})
    fusion = bundle.fusion("hybrid")
    return Monitor(mcfg, bundle.envelope, clf, prior, det, fusion)


@contextmanager
def _mkldnn(enabled: bool) -> Iterator[None]:
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = enabled
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def best_mkldnn(paper: Monitor, rec: Recording, opts: BenchOptions) -> dict[str, Any]:
    """The published pipeline's faster eager-torch setting: oneDNN on or off (off is ~2x
    faster for the LSTM on small batches here). A short probe of each; the baseline is then
    measured at its best, so the ratio is not flattered by a slow setting."""
    n = max(50, min(500, opts.baseline_samples // 3))
    p50 = {}
    for flag in (True, False):
        with _mkldnn(flag):
            p50[flag] = bench_monitor_step(paper, rec, n, min(opts.warmup, 100))["step_us"]["p50"]
    best = min(p50, key=p50.get)
    return {"enabled": best, "probe_p50_us": {"on": p50[True], "off": p50[False]}}


# ---- the whole benchmark ---------------------------------------------------------------------


def machine() -> dict[str, Any]:
    """CPU model, cores, load, library versions and thread settings of this run."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model or platform.processor(),
        "logical_cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_avg_1_5_15": [round(x, 2) for x in os.getloadavg()],
        "nice": os.nice(0),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        "torch_threads": torch.get_num_threads(),
        "onnxruntime_threads": 1,
        "mkldnn_enabled": bool(torch.backends.mkldnn.enabled),
        "platform": platform.platform(),
    }


def set_threads(n: int = 1) -> None:
    """torch at n threads (1: one core; onnxruntime sessions here are made with one)."""
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # can only be set before torch starts parallel work
        pass


def train_models(recs: Sequence[Recording], opts: BenchOptions) -> MonitorBundle:
    """Models for the bench (hybrid setup, the size asked for, few epochs: speed only)."""
    cfg = TrainConfig(
        size=opts.size,
        context_epochs=opts.context_epochs,
        detector_epochs=opts.detector_epochs,
        seed=opts.seed,
        progress=False,
        refit_context=False,  # its validation recording is one of recs
        preset="none",  # the bench's own settings (README's speed figures), not a preset's
    )
    return train(list(recs), list(recs[:1]), cfg, setups=SETUPS)  # the CNN row too


def stage_labels(m: Monitor) -> dict[str, str]:
    """Table labels that name the monitor's own parts (classifier, prior, detector)."""
    clf = classifier_name(m.classifier).replace("TCNGestureClassifier", "TCN")
    clf = clf.replace("LSTMGestureClassifier", "LSTM")
    prior = prior_kind(m.prior) if m.uses_prior else "no"
    det = m.detectors
    if det is None:
        what = "none"
    elif getattr(det, "inputs", "window") == "gesture":
        what = f"shared {getattr(det.model, 'kind', '')}, numba"
    else:
        what = "per-gesture CNN, onnxruntime"
    return {
        "context_tick_us": f"context tick (features, {clf}, {prior} prior)",
        "detector_tick_us": f"detector tick ({what})",
    }


def _stage(progress: bool, name: str) -> None:
    if progress:
        print(f"  {name} ...", flush=True)


def run_bench(
    rec: Recording,
    bundle: MonitorBundle,
    opts: BenchOptions,
    train_recs: Sequence[Recording] | None,
    replay: Callable,
    workdir: str | Path | None = None,
) -> dict[str, Any]:
    """Every measurement on `rec` with the models in `bundle` (ours: backend "fast")."""
    set_threads(opts.threads)
    result: dict[str, Any] = {"machine_start": machine()}
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        tmp = Path(tmp)
        models = tmp / "models"
        save_bundle(bundle, models, onnx=True)
        ours_b = load_bundle(models, backend="fast")
        ours = ours_b.monitor("hybrid")
        n, w = opts.samples, opts.warmup
        result["log"] = {
            "name": rec.name,
            "samples": len(rec.t),
            "duration_s": round(float(rec.t[-1] - rec.t[0]) + 1.0 / rec.rate_hz, 3),
            "rate_hz": rec.rate_hz,
            "arms": list(rec.kin.arms),
            "model_rate_hz": ours.config.model_rate_hz,
            "classifier": type(ours.classifier).__name__,
            "size": opts.size,
            "backend": "fast: TCN step, gesture prior, gesture features and shared detector "
            "compiled (numba); LSTM and CNN detectors in onnxruntime (1 thread)",
        }
        result["labels"] = stage_labels(ours)
        _stage(opts.progress, "twin step")
        _record(result, "twin_step_us", *bench_twin(rec, n, w))
        _stage(opts.progress, "envelope step")
        _record(result, "envelope_step_us", *bench_envelope(ours, rec, n, w))
        _stage(opts.progress, "context tick")
        _record(result, "context_tick_us", *bench_context_tick(ours, rec, n, w))
        _stage(opts.progress, "detector tick")
        dt = bench_detector_tick(ours_b, rec, n, w)
        if dt is not None:
            _record(result, "detector_tick_us", *dt)
        else:
            result["detector_tick_us"] = stats(np.zeros(0))
        _stage(opts.progress, f"MonitorStream.step over {len(rec.t)} samples")
        ms = bench_monitor_step(ours, rec, None, w)
        result["monitor_step_us"] = ms.pop("step_us")
        result["monitor_step_cpu_us"] = ms.pop("step_cpu_us")
        result["monitor_step_detail"] = ms
        if ours_b.non_context is not None:
            _stage(opts.progress, "MonitorStream.step, a detector CNN on every tick")
            nc = ours_b.fusion("non-context")
            fusion = Fusion("hybrid", nc.thresholds, policy=nc.policy)
            worst = Monitor(ours.config, ours.envelope, ours.classifier, ours.prior,
                            ours_b.non_context, fusion, ours.backend)  # fmt: skip
            wm = bench_monitor_step(worst, rec, None, w)
            result["monitor_step_worst_us"] = wm["step_us"]
            result["monitor_step_worst_cpu_us"] = wm["step_cpu_us"]
        _stage(opts.progress, "MonitorStream.step, ONNX backend")
        onnx_m = load_bundle(models, backend="onnx").monitor("hybrid")
        om = bench_monitor_step(onnx_m, rec, min(len(rec.t), n), w)
        result["monitor_step_onnx_us"], result["monitor_step_onnx_cpu_us"] = (
            om["step_us"], om["step_cpu_us"])  # fmt: skip
        _stage(opts.progress, "published architecture")
        paper = paper_monitor(bundle, train_recs or [rec], opts.seed)
        mkldnn = result["eager_torch_mkldnn"] = best_mkldnn(paper, rec, opts)
        torch_ours = bundle.monitor("hybrid")  # the same trained models in eager torch
        with _mkldnn(mkldnn["enabled"]):
            tm = bench_monitor_step(torch_ours, rec, min(len(rec.t), opts.baseline_samples), w)
            pb = bench_monitor_step(paper, rec, opts.baseline_samples, w)
        result["monitor_step_torch_us"] = tm["step_us"]
        result["monitor_step_torch_cpu_us"] = tm["step_cpu_us"]
        result["paper_baseline_step_us"] = pb.pop("step_us")
        result["paper_baseline_step_cpu_us"] = pb.pop("step_cpu_us")
        result["paper_baseline_detail"] = pb
        result["ratio_p99"] = round(
            result["paper_baseline_step_us"]["p99"] / result["monitor_step_us"]["p99"], 2
        )
        if "monitor_step_worst_us" in result:  # both with a CNN on every model tick
            for suffix in ("us", "cpu_us"):
                base = result[f"paper_baseline_step_{suffix}"]["p99"]
                key = "ratio_p99_worst" + ("_cpu" if suffix == "cpu_us" else "")
                result[key] = round(base / result[f"monitor_step_worst_{suffix}"]["p99"], 2)
        result["ratio_p99_cpu"] = round(
            result["paper_baseline_step_cpu_us"]["p99"] / result["monitor_step_cpu_us"]["p99"], 2
        )
        _stage(opts.progress, "offline Monitor.run")
        off = bench_offline(ours, rec, opts.offline_repeats)
        result["offline"] = off
        result["offline_x_realtime"] = off["x_realtime"]
        _stage(opts.progress, "replay with MCAP output")
        rp = bench_replay(rec, tmp, models, replay)
        rp["parts"] = replay_parts(ours, rec, tmp)
        result["replay"] = rp
        result["replay_x_realtime"] = rp["x_realtime"]
    result["machine"] = machine()
    result["targets"] = check_targets(result)
    return result
