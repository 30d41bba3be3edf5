"""Campaigns and task maps on a real Dask LocalCluster (worker processes on 127.0.0.1).

One cluster of 2 worker processes serves the module. The campaign is tiny (2 demonstrations
at 50 Hz, 20 s, 4 runs) and compared file by file, byte for byte, with the local run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import cloudpickle
import numpy as np
import psutil
import pytest
import torch
from conftest import TINY_CAMPAIGN

from monitors.evaluation.evaluate import run_protocol, summarize
from monitors.evaluation.evaluate_tasks import run_protocols
from monitors.learn.recording import load_folder
from monitors.learn.train import TrainConfig
from robots.errors import InputError
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.campaign import MANIFEST, load_campaign, run_campaign
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from twin.cli.cluster import add_cluster_arg
from twin.cluster import ClusterError, TaskFailures, map_tasks, open_cluster, parse_cluster
from twin.jsonio import to_jsonable as clean_json
from twin.logs import write_trajectory

ROOT = Path(__file__).resolve().parent.parent

CAMPAIGN = TINY_CAMPAIGN


@pytest.fixture(scope="module")
def cluster():
    # the workers import this module's task functions by value (tests/ is not a package)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    with open_cluster("local:2") as c:
        yield c
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "tiny.yaml"
    path.write_text(CAMPAIGN)
    return load_campaign(path)


@pytest.fixture(scope="module")
def local_run(campaign, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local")
    run_campaign(campaign, out, workers=1, progress=False)
    return out


def _files(folder: Path) -> dict[str, bytes]:
    names = ["campaign.json", "summary.md", *(f"demos/{p.name}" for p in folder.glob("demos/*"))]
    names += [f"runs/{p.name}" for p in folder.glob("runs/*.mcap")]
    return {n: (folder / n).read_bytes() for n in sorted(names)}


# ---------------------------------------------------------------- campaign


def test_cluster_campaign_is_byte_for_byte_the_local_run(cluster, campaign, local_run, tmp_path):
    res = run_campaign(campaign, tmp_path / "c", progress=False, cluster=cluster)
    assert res["totals"]["runs"] == 4 and res["totals"]["errors"] == 4
    want, got = _files(local_run), _files(tmp_path / "c")
    assert len([n for n in want if n.startswith("runs/")]) == 4
    assert got.keys() == want.keys()
    assert [n for n in want if got[n] != want[n]] == []
    assert not (tmp_path / "c" / ".partial").exists()


def test_workers_return_bytes_when_they_do_not_see_the_folder(
    cluster, campaign, local_run, tmp_path
):
    apart = dataclasses.replace(cluster, shared=False)  # the client writes every log
    run_campaign(campaign, tmp_path / "r", progress=False, cluster=apart)
    assert _files(tmp_path / "r") == _files(local_run)


def test_resume_skips_complete_runs_and_redoes_damaged_ones(cluster, campaign, local_run, tmp_path):
    out = tmp_path / "c"
    run_campaign(campaign, out, progress=False, cluster=cluster)
    runs = sorted((out / "runs").glob("*.mcap"))
    before = {p.name: p.stat().st_mtime_ns for p in runs}
    runs[0].unlink()  # missing
    runs[1].write_bytes(runs[1].read_bytes()[:-100])  # cut short (a crash mid-copy)
    with open(out / MANIFEST, "a") as f:
        f.write('{"run": 2, "key": "')  # an append cut short
    time.sleep(0.01)
    run_campaign(campaign, out, progress=False, cluster=cluster)
    after = {p.name: p.stat().st_mtime_ns for p in sorted((out / "runs").glob("*.mcap"))}
    redone = sorted(n for n in after if after[n] != before[n])
    assert redone == [runs[0].name, runs[1].name]
    assert _files(out) == _files(local_run)
    text = (out / MANIFEST).read_text()
    assert '\n{"run": 2, "key": "\n' in text  # the torn line stays alone, ignored
    lines = [json.loads(x) for x in text.splitlines() if x.endswith("}")]
    assert sorted(x["run"] for x in lines) == [0, 0, 1, 1, 2, 3]  # appended, not rewritten


def test_resume_does_not_keep_runs_of_another_campaign(cluster, campaign, tmp_path):
    out = tmp_path / "c"
    run_campaign(campaign, out, progress=False, cluster=cluster)
    other = dataclasses.replace(campaign, seed=6)  # same names, other draws
    res = run_campaign(other, out, progress=False, cluster=cluster)
    fresh = run_campaign(other, None, progress=False)
    assert res["runs"] == [r | {"log": f"runs/{r['run']:04d}.mcap"} for r in fresh["runs"]]


# ---------------------------------------------------------------- task maps


def _flaky(item: tuple[str, str], attempts: str) -> str:
    """'ok' succeeds, 'once' fails on its first try, 'never' always fails; each try is logged."""
    name, _ = item
    log = Path(attempts) / name
    n = len(log.read_text()) if log.exists() else 0
    log.write_text("x" * (n + 1))
    if name == "never" or (name == "once" and n == 0):
        raise RuntimeError(f"boom in {name}")
    return name.upper()


def test_failed_task_is_retried_once_then_reported_by_key(cluster, tmp_path, capsys):
    items = [("ok", ""), ("once", ""), ("never", ""), ("ok2", "")]
    keys = ["run-a", "run-b", "run-c", "run-d"]
    m = map_tasks(
        _flaky, items, keys=keys, cluster=cluster, shared={"attempts": str(tmp_path)},
        progress=True, desc="flaky",
    )  # fmt: skip
    assert m.results == {"run-a": "OK", "run-b": "ONCE", "run-d": "OK2"}
    assert list(m.failures) == ["run-c"] and "boom in never" in m.failures["run-c"]
    tries = {p.name: len(p.read_text()) for p in tmp_path.iterdir()}
    assert tries == {"ok": 1, "once": 2, "never": 2, "ok2": 1}
    err = capsys.readouterr().err  # not a terminal: one line per finished task
    assert "flaky: 4/4 (3 done, 1 failed)" in err and "run-c FAILED (RuntimeError" in err
    with pytest.raises(TaskFailures, match="run-c: RuntimeError: boom in never"):
        m.values()


def _fold_score(fold: tuple[list[int], list[int]], x: np.ndarray, y: np.ndarray) -> dict:
    """A fold of an evaluation: fit on the training part, score the held-out part."""
    train, test = fold
    w, *_ = np.linalg.lstsq(x[train], y[train], rcond=None)
    err = x[test] @ w - y[test]
    return {"w": w, "mse": float(np.mean(err**2)), "test": test}


def test_two_fold_evaluation_matches_the_local_map(cluster):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4000, 8))
    y = x @ rng.normal(size=8) + 0.1 * rng.normal(size=4000)
    idx = list(range(4000))
    folds = [(idx[2000:], idx[:2000]), (idx[:2000], idx[2000:])]
    shared = {"x": x, "y": y}  # scattered once, not shipped with each fold
    here = map_tasks(_fold_score, folds, keys=["fold0", "fold1"], shared=shared)
    there = map_tasks(_fold_score, folds, keys=["fold0", "fold1"], shared=shared, cluster=cluster)
    assert list(there.results) == ["fold0", "fold1"] and not there.failures
    for k in here.results:
        assert np.array_equal(here.results[k]["w"], there.results[k]["w"])
        assert here.results[k]["mse"] == there.results[k]["mse"] < 0.02


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """4 simulated Raven II demonstrations (100 Hz, 12 s) and a grasper fault in G5 in each,
    written as MCAP logs and read back as the evaluation reads them."""
    root = tmp_path_factory.mktemp("eval_data")
    scn = load_scenario(ROOT / "scenarios/library/grasper_g5.yaml")
    for k, (s, trial) in enumerate([(1, 1), (1, 2), (2, 1), (2, 2)]):
        d = simulate_demo("raven2", s, trial, demo_rng(0, s, trial), rate_hz=100.0,
                          duration_s=12.0, seed=0)  # fmt: skip
        write_trajectory(root / f"S{s}_T{trial:02d}.mcap", label(d))
        write_trajectory(root / f"run{k}.mcap", label(inject(d, scn, np.random.default_rng(k))))
    return load_folder(root, progress=False)


TIMINGS = {"train_s", "timings", "compute_ms_per_sample", "compute_ms_per_sample_std"}


def _no_timings(x):
    if isinstance(x, dict):
        return {k: _no_timings(v) for k, v in x.items() if k not in TIMINGS}
    if isinstance(x, list):
        return [_no_timings(v) for v in x]
    return x


@pytest.fixture
def one_torch_thread():
    """torch on one thread here, like the workers (OMP_NUM_THREADS=1), whichever test ran
    before: float sums on more threads differ in the last bit."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_two_fold_protocol_on_the_cluster_equals_the_local_run(
    cluster, recordings, one_torch_thread
):
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=1, progress=False)
    local = {s: run_protocol(recordings, "kfold", replace(cfg, seed=s), k=2) for s in (0, 1)}
    there = run_protocols(recordings, "kfold", cfg, [0, 1], k=2, cluster=cluster)
    assert list(there) == [0, 1]
    for seed, ev in there.items():
        assert [f.name for f in ev.folds] == ["fold-1/2", "fold-2/2"]
        assert [t.name for t in ev.truths] == [t.name for t in local[seed].truths]
        for a, b in zip(ev.truths, local[seed].truths, strict=True):
            assert np.array_equal(a.estimated, b.estimated)
        for setup in ev.setups:
            for a, b in zip(ev.outputs[setup], local[seed].outputs[setup], strict=True):
                assert np.array_equal(a.p_unsafe, b.p_unsafe) and np.array_equal(a.alarm, b.alarm)
        summary = _no_timings(clean_json(summarize(ev)))
        assert summary == _no_timings(clean_json(summarize(local[seed])))
    # the seeds differ (so the comparison above could fail), and the cluster path of
    # run_protocol is the same map
    assert not np.array_equal(there[0].outputs["learned"][0].p_unsafe,
                              there[1].outputs["learned"][0].p_unsafe)  # fmt: skip
    one = run_protocol(recordings, "kfold", replace(cfg, seed=1), k=2, cluster=cluster)
    assert _no_timings(clean_json(summarize(one))) == _no_timings(clean_json(summarize(there[1])))


# ---------------------------------------------------------------- the cluster itself


@pytest.mark.parametrize(
    "text",
    ["", "locale", "local:", "local:0", "local:-2", "local:two", "remote", "tcp://", "tcp://h",
     "tcp://h:0", "tcp://h:70000", "http://127.0.0.1:8786", "127.0.0.1:8786", "tcp://a b:1"],
)  # fmt: skip
def test_bad_cluster_strings_are_input_errors(text):
    with pytest.raises(ClusterError, match="--cluster") as e:
        parse_cluster(text)
    assert isinstance(e.value, InputError)


def test_good_cluster_strings():
    assert parse_cluster("local:3").workers == 3 and parse_cluster("local").kind == "local"
    assert parse_cluster("tcp://10.0.0.2:8786").address == "tcp://10.0.0.2:8786"


def test_cluster_flag_exits_2_with_the_message(capsys):
    p = argparse.ArgumentParser(prog="twin campaign")
    add_cluster_arg(p)
    assert p.parse_args([]).cluster is None
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--cluster", "local:0"])
    assert e.value.code == 2 and "expected local:N" in capsys.readouterr().err


def test_unreachable_scheduler_is_an_input_error():
    t0 = time.perf_counter()
    with pytest.raises(ClusterError, match="no scheduler answered"):
        with open_cluster("tcp://127.0.0.1:9", timeout_s=2):
            pass
    assert time.perf_counter() - t0 < 30


def test_local_cluster_listens_on_loopback_only(cluster):
    me = psutil.Process()
    procs = [me, *me.children(recursive=True)]
    listening = [
        s.laddr for p in procs for s in p.net_connections("inet") if s.status == psutil.CONN_LISTEN
    ]
    assert len(listening) >= 3  # scheduler, 2 workers (and their nannies)
    assert {a.ip for a in listening} == {"127.0.0.1"}


SIGTERM_SCRIPT = """
import sys, time, psutil
from twin.cluster import open_cluster
if __name__ == "__main__":
    try:
        with open_cluster("local:1") as c:
            me = psutil.Process()
            kids = [p.pid for p in me.children(recursive=True)
                    if "resource_tracker" not in " ".join(p.cmdline())]
            ports = [s.laddr.port for p in [me, *map(psutil.Process, kids)]
                     for s in p.net_connections("inet") if s.status == psutil.CONN_LISTEN]
            print(" ".join(map(str, kids)), "|", " ".join(map(str, ports)), flush=True)
            time.sleep(120)
    except KeyboardInterrupt:
        print("closed", c.client.status, flush=True)  # the with-block's cleanup ran
"""


def test_sigterm_closes_the_cluster_and_its_processes(tmp_path):
    script = tmp_path / "hold.py"
    script.write_text(textwrap.dedent(SIGTERM_SCRIPT))
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, env=env)
    try:
        kids_text, ports_text = proc.stdout.readline().decode().split("|")
        kids, ports = [int(x) for x in kids_text.split()], [int(x) for x in ports_text.split()]
        assert kids and ports
        proc.send_signal(signal.SIGTERM)
        assert proc.stdout.read().decode().split() == ["closed", "closed"]
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(psutil.pid_exists(k) for k in kids):
        time.sleep(0.1)
    assert [k for k in kids if psutil.pid_exists(k)] == []
    left = {c.laddr.port for c in psutil.net_connections("inet") if c.status == "LISTEN"}
    assert left.isdisjoint(ports)
