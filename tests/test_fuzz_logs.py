"""A short seeded sample of benchmarks/fuzz.py: mutated real logs never crash the reader.

260 cases (truncation, bit flips, zeroed and duplicated ranges, huge numbers) through
`read_log` (200) and `twin info` (60): each ends read (maybe with the truncation warning) or
with a clean LogError / exit 2, within 2x the unmutated input's memory. The full run
(>= 10,000 cases) and its counts are in docs/logs.md.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz.py"
_spec = importlib.util.spec_from_file_location("fuzz", _PATH)
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz"] = fuzz  # its dataclass looks itself up there
_spec.loader.exec_module(fuzz)


def test_seeded_fuzz_sample_has_no_crash() -> None:
    for runner, cases in (("read_log", 200), ("info", 60)):
        res = fuzz.fuzz(cases, seed=7, runners=[runner], timed=False)
        assert res["failures"] == []
        counts = res["counts"][runner]
        assert sum(counts.values()) == cases
        assert counts.get("error", 0) > cases // 4 and counts.get("ok", 0) > cases // 20


def test_mutations_change_the_input_deterministically() -> None:
    data = bytes(range(256)) * 8
    for kind in fuzz.MUTATIONS:
        a = fuzz.mutate(data, kind, np.random.default_rng([1, 2]))
        b = fuzz.mutate(data, kind, np.random.default_rng([1, 2]))
        assert a == b and a != data
