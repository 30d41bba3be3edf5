"""`make bench-check`: the targets it reads from docs/performance.md are the bench's own
(`TARGETS`), and a bench JSON is judged figure by figure, misses named with how far off."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from twin.cli.bench_report import TARGETS

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_tested", _BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


bench_check, results = _load("bench_check"), _load("results")


def test_the_page_lists_the_bench_targets():
    page = {t.key: (t.op, t.bound) for t in bench_check.targets()}
    code = {".".join(path): (op, bound) for path, op, bound in TARGETS.values()}
    assert page == code


def test_a_bench_json_is_checked_figure_by_figure(tmp_path, capsys):
    result = {
        "monitor_step_us": {"p99": 40.0, "p50": 25.0},
        "monitor_step_cpu_us": {"max_tick": 250.0},
        "ratio_p99": 10.0,
        "offline_x_realtime": 1500.0,
        "replay_x_realtime": 30.0,
        "machine_start": {"load_avg_1_5_15": [0.1, 0.2, 0.3]},
    }
    lines, missed = bench_check.check(result, bench_check.targets())
    text = "\n".join(lines)
    assert missed == 3  # p50, ratio, replay
    assert "monitor_step_us.p50" in text and "MISSED (1.25x off)" in text
    assert "ratio_p99" in text and "MISSED (2.00x off)" in text
    assert "evaluate_paper_grid_s" in text and "not measured" in text
    path = tmp_path / "b.json"
    path.write_text(json.dumps(result))
    assert bench_check.main(["--json", str(path)]) == 1
    assert "3 of 9 targets missed" in capsys.readouterr().out
    result["monitor_step_us"]["p50"], result["ratio_p99"] = 10.0, 25.0
    result["replay_x_realtime"] = 61.0
    path.write_text(json.dumps(result))
    assert bench_check.main(["--json", str(path)]) == 0


def test_a_page_without_targets_is_refused(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# Performance\n\nno table here\n")
    with pytest.raises(bench_check.CheckError, match="no '## Targets'"):
        bench_check.targets(page)
    assert bench_check.main(["--page", str(page), "--json", str(page)]) == 2


def test_make_results_adopts_a_bench_json_and_writes_the_tables_from_it(tmp_path):
    """`make results BENCH=B.json`: the README's performance block comes from that JSON."""
    root = Path(__file__).resolve().parents[1]
    folder = tmp_path / "results"
    folder.mkdir()
    for f in (root / "docs" / "results").glob("*.json"):
        (folder / f.name).write_text(f.read_text())
    bench = json.loads((folder / "bench.json").read_text())
    bench["monitor_step_us"]["p99"] = 12.3
    new = tmp_path / "b.json"
    new.write_text(json.dumps(bench))
    (tmp_path / "README.md").write_text((root / "README.md").read_text())
    argv = ["--root", str(tmp_path), "--results", str(folder), "--bench", str(new)]
    assert results.main(argv) == 0
    assert "p99 12.3 µs" in (tmp_path / "README.md").read_text()
    new.write_text(json.dumps({"not": "a bench"}))
    assert results.main(argv) == 2
