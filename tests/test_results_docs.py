"""The README and the docs agree with the results JSONs, and the user pages carry no history.

(a) benchmarks/results.py --check on the committed pages and docs/results/*.json: every
generated block matches what its JSON gives; (b) the check can fail: a changed figure in a
small JSON made here is named; (c) README.md and docs/*.md (docs/notes.md, the history page,
left out) carry no issue numbers, no session narrative and no dates of work."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("results_docs", ROOT / "benchmarks" / "results.py")
results = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = results  # dataclasses look their module up
_spec.loader.exec_module(results)

# The blocks each page must hold (so that deleting one is not "agreement").
EXPECTED = {
    "README.md": {"demo", "jigsaws", "bench"},
    "docs/results.md": {"sources", "demo", "demo-eval", "demo-eval-safety", "np-loso", "kt-loso"},
    "docs/performance.md": {"bench-full"},
}


def test_committed_pages_agree_with_the_jsons():
    assert results.check(ROOT) == []
    assert results.main(["--check"]) == 0
    for page, names in EXPECTED.items():
        found = {name for name, _, _ in results.blocks_in((ROOT / page).read_text(), page)}
        assert names <= found, f"{page} lacks blocks {sorted(names - found)}"


def test_every_table_names_the_command_of_its_json():
    r = results.Results(ROOT / results.RESULTS_DIR)
    for name, src in results.SOURCES.items():
        cmd = r.command(name)
        assert cmd.startswith("twin "), (name, cmd)
        if src.kind == "evaluate":  # the command the JSON itself records
            assert cmd == r(name)["protocol"]["command"]
            assert f"--json {results.RESULTS_DIR}/{src.file}" in cmd
    readme = (ROOT / "README.md").read_text()
    for name in ("demo", "np_loso", "kt_loso", "bench"):
        assert f"`{r.command(name)}`" in readme, name


def tiny_demo(auc: float) -> dict:
    setup = {"auc": auc, "f1": 0.5, "reaction_ms_mean": 120.0, "early_pct": 50.0}
    return {
        "setups": {"hybrid": setup | {"false_alarms_per_min": None}},
        "gesture": {"accuracy": 0.9, "raw": {"accuracy": 0.85}},
        "n_test_recordings": 2,
        "n_test_samples": 1000,
    }


def test_a_changed_figure_is_detected(tmp_path, capsys):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    demo = tmp_path / "docs" / "results" / "demo.json"
    demo.write_text(json.dumps(tiny_demo(0.75)))
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- results:begin demo -->\n<!-- results:end demo -->\n\ntail\n")
    assert results.check(tmp_path) == [
        "README.md: block 'demo' differs from what docs/results/ gives (run `make results`)"
    ]
    assert results.write(tmp_path) == ["README.md"]
    text = readme.read_text()
    assert "| hybrid | 0.750 | 0.500 | +120 | 50 | n/a |" in text
    assert "`twin demo --no-view`" in text and text.endswith("\n\ntail\n")
    assert results.check(tmp_path) == [] and results.write(tmp_path) == []

    demo.write_text(json.dumps(tiny_demo(0.76)))  # the JSON moves, the page does not
    assert results.main(["--check", "--root", str(tmp_path)]) == 1
    assert "README.md: block 'demo' differs" in capsys.readouterr().err
    readme.write_text(text.replace("0.750", "0.760"))  # a hand edit that matches again
    assert results.main(["--check", "--root", str(tmp_path)]) == 0


def test_markers_must_pair_up(tmp_path):
    (tmp_path / "README.md").write_text("<!-- results:begin demo -->\nno end\n")
    assert results.check(tmp_path) == ["README.md: block 'demo' has no end marker"]
    (tmp_path / "README.md").write_text("<!-- results:begin nope -->\n<!-- results:end nope -->\n")
    assert "unknown block 'nope'" in results.check(tmp_path)[0]
    (tmp_path / "README.md").write_text("<!-- results:begin demo -->\n<!-- results:end demo -->\n")
    assert "demo.json is missing" in results.check(tmp_path)[0]


def test_bench_command_from_its_options():
    assert results.bench_command({"quick": False, "seed": 0, "json": "b.json"}) == (
        "twin bench --json b.json"
    )
    assert results.bench_command({"quick": True, "models": "m", "threads": 1}) == (
        "twin bench --quick --models m"
    )


# --- (c) user pages: no development narrative ---------------------------------------------

ORDINALS = (
    "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|"
    "previous|earlier|later|last|next"
)
NARRATIVE = {
    "an issue number": re.compile(r"\bissues?[ -]#?\d+", re.I),
    "a #number reference": re.compile(r"(?<![\w&])#\d+\b"),
    "a session of work": re.compile(rf"\b(?:{ORDINALS}) session|\bsessions? (?:of work|\d+)", re.I),
    "a round of work": re.compile(r"\brounds? of work\b", re.I),
    "a date": re.compile(r"\b20\d\d-[01]\d(?:-[0-3]\d)?\b"),
}


def user_pages() -> list[Path]:
    docs = sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "notes.md")
    return [ROOT / "README.md"] + docs


def narrative(text: str) -> list[str]:
    hits = []
    for n, line in enumerate(text.splitlines(), 1):
        for what, rx in NARRATIVE.items():
            hits += [f"line {n}: {what}: {m.group(0)!r}" for m in rx.finditer(line)]
    return hits


def test_the_narrative_patterns_catch_what_they_should():
    assert len(narrative("issue 14, eighth session; see #12 (2026-12-22)")) == 4
    assert narrative("onnxruntime sessions, one thread; step 3 of 5; &#123; 20 Hz") == []


@pytest.mark.parametrize("page", user_pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_user_pages_carry_no_development_narrative(page):
    assert narrative(page.read_text()) == []
