"""A short seeded sample of benchmarks/fuzz_inputs.py: mutated scenario and campaign YAML,
JIGSAWS folders, model folders and ROS bags never crash their parser.

260 cases in all (truncation, bit flips, zeroed and duplicated ranges, huge numbers, values
of another type): each parses or ends in the parser's InputError (exit 2 in the CLI), within
2x the unmutated input's memory. The full counts are in docs/reliability.md.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, _BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # its dataclasses look themselves up there
    spec.loader.exec_module(mod)
    return mod


_load("fuzz")
fuzz_inputs = _load("fuzz_inputs")


@pytest.mark.parametrize(
    "parser,cases",
    [("scenario", 100), ("campaign", 40), ("jigsaws", 80), ("model", 20), ("rosbag", 20)],
)
def test_seeded_sample_has_no_crash(parser, cases):
    res = fuzz_inputs.fuzz_parser(parser, cases, seed=3, timed=False)
    assert res["failures"] == []
    counts = res["counts"]
    assert sum(counts.values()) == cases
    assert counts.get("error", 0) > cases // 4  # the mutations do reach the checks
    if parser == "rosbag":  # ROS 1, both ROS 2 storage files and the ROS 2 metadata
        assert set(res["by_file"]) == {
            "dvrk_ros1.bag", "dvrk_sqlite3.db3", "dvrk_mcap.mcap", "metadata.yaml"
        }  # fmt: skip


def test_damaged_weight_files_found_by_fuzzing_are_clean_errors():
    # model-folder cases of `fuzz.py --parser model --cases 10000 --seed 0` that crashed with
    # IndexError inside torch.load(weights_only=True) before model_io caught it
    res = fuzz_inputs.fuzz_parser("model", 0, seed=0, timed=False, only=[298, 995, 2251])
    assert res["failures"] == []
    assert sum(res["counts"].values()) == 3


def test_bag_metadata_with_a_list_for_a_topic_name_is_a_clean_error():
    # cases of `fuzz.py --parser rosbag --cases 10000 --seed 0` that crashed with TypeError
    res = fuzz_inputs.fuzz_parser("rosbag", 0, seed=0, timed=False, only=[1937, 2231, 2873])
    assert [f for f in res["failures"] if f["outcome"] == "crash"] == []


def test_retype_replaces_a_value_deterministically():
    import numpy as np

    data = b"id: a\nfaults:\n  - {target: grasper_angle, value: 1.0}\n"
    a = fuzz_inputs.retype(data, np.random.default_rng([1, 2]))
    assert a == fuzz_inputs.retype(data, np.random.default_rng([1, 2])) and a != data


def test_a_bound_crossed_once_is_not_held_against_the_input(tmp_path):
    # tracemalloc counts every thread: a stray allocation in the first read (in CI, a dask
    # IO loop earlier tests left running) must not make the case a "memory" failure
    fuzz = sys.modules["fuzz"]
    base = fuzz.Baseline(peak=10_000, seconds=0.01)
    reads = []

    def stray_once(path):
        reads.append(path)
        if len(reads) == 1:
            blob = bytearray(4 * 2**20)
            del blob
        return "ok"

    def greedy(path):
        blob = bytearray(4 * 2**20)
        return "ok" if blob else "error"

    assert fuzz.judged(stray_once, tmp_path, base, timed=False)[0] == "ok"
    assert len(reads) == 2  # measured again
    out, peak, _, detail, _ = fuzz.judged(greedy, tmp_path, base, timed=False)
    assert out == "memory" and peak > 4 * 2**20 and "unmutated" in detail
