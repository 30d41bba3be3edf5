"""What the command line writes: strict JSON (null for NaN), plain progress lines off a
terminal, and output folders that are refused when not empty unless --overwrite."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from twin.cli import main
from twin.cli.scenarios import simulate_owns
from twin.jsonio import dumps, write_json
from twin.progress import progress, set_plain, step_line


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_nan_inf_and_numpy_become_strict_json(tmp_path):
    result = {  # the shape of the demo's results.json and the bench's bench.json
        "setups": {
            "hybrid": {"f1": np.float32(0.5), "auc": math.nan, "reaction_ms_mean": -math.inf}
        },
        "p99": np.float64("nan"),
        "n": np.int64(3),
        "met": np.bool_(True),
        "curve": np.array([0.1, np.nan, 1.0]),
        "pair": (1.0, float("inf")),
        np.int64(7): "numpy key",
    }
    doc = _strict(write_json(tmp_path / "r.json", result).read_text())
    assert doc["setups"]["hybrid"] == {"f1": 0.5, "auc": None, "reaction_ms_mean": None}
    assert doc["p99"] is None and doc["n"] == 3 and doc["met"] is True
    assert (
        doc["curve"] == [0.1, None, 1.0] and doc["pair"] == [1.0, None] and doc["7"] == "numpy key"
    )
    with pytest.raises(ValueError):
        _strict(json.dumps({"x": math.nan}))  # the check itself refuses a bare NaN
    assert "NaN" not in dumps(result) and "Infinity" not in dumps(result)


def test_progress_off_a_terminal_prints_one_plain_line_per_step():
    stream = io.StringIO()  # not a terminal
    assert list(progress(["a", "b", "c"], "simulate", "demo", stream=stream)) == ["a", "b", "c"]
    lines = stream.getvalue().splitlines()
    assert len(lines) == 3 and "\r" not in stream.getvalue() and "\x1b" not in stream.getvalue()
    assert lines[0].startswith("simulate: 1/3 demo, ") and lines[-1].startswith(
        "simulate: 3/3 demo"
    )
    assert lines[-1].endswith("ETA 0 s")
    assert step_line("load", "rec", 2, 4, 3.0) == "load: 2/4 rec, 3.0 s, ETA 3 s"
    assert step_line("load", "rec", 5, None, 1.25) == "load: 5 rec done, 1.2 s"


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_quiet_forces_plain_lines_on_a_terminal_and_disabled_prints_nothing():
    tty = _Terminal()
    list(progress(range(2), "x", stream=tty))
    assert "\r" in tty.getvalue()  # a redrawn tqdm bar on a terminal
    set_plain(True)
    try:
        tty = _Terminal()
        list(progress(range(2), "x", stream=tty))
        assert (
            tty.getvalue().splitlines()
            == [line for line in tty.getvalue().splitlines() if line.startswith("x: ")]
            and len(tty.getvalue().splitlines()) == 2
        )
    finally:
        set_plain(False)
    quiet = io.StringIO()
    list(progress(range(2), "x", enabled=False, stream=quiet))
    assert quiet.getvalue() == ""


SIM = ["simulate", "--subjects", "1", "--demos", "1", "--duration", "10", "--rate", "100"]


def test_simulate_refuses_a_non_empty_folder_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    stale = out / "block_transfer_dvrk_S9_T01.mcap"  # an earlier run's log
    stale.write_bytes(b"old")
    mine = out / "notes.txt"  # not the command's: kept
    mine.write_text("keep")
    assert main([*SIM, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert stale.exists()
    assert main([*SIM, "--out", str(out), "--overwrite", "--quiet"]) == 0
    assert not stale.exists() and mine.read_text() == "keep"
    logs = sorted(out.glob(simulate_owns("block_transfer")[0]))
    assert [p.name for p in logs] == ["block_transfer_raven2_S1_T01.mcap"]
    assert "simulate raven2: 1/1 demo" in capsys.readouterr().err  # --quiet: plain lines


CAMPAIGN = """
id: tiny
seed: 5
demos:
  simulate: {robot: raven2, subjects: 1, demos: 1, seed: 1, rate_hz: 50, duration_s: 12}
grid:
  - name: grasper
    columns: {grasper target: either}
    product:
      - - {id: drop, target: grasper_angle, arm: transfer, window: {start: 0.55, end: 0.70},
           value: {ramp: [1.3, 1.4], theta: 0.001}}
"""


def test_campaign_refuses_a_non_empty_folder_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "camp"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / "0099.mcap").write_bytes(b"stale")
    (out / "mine.txt").write_text("keep")
    spec = tmp_path / "c.yaml"
    spec.write_text(CAMPAIGN)
    assert main(["campaign", str(spec), "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "runs" / "0099.mcap").exists()
    assert main(["campaign", str(spec), "--out", str(out), "--overwrite", "--quiet"]) == 0
    printed = capsys.readouterr()
    assert not (out / "runs" / "0099.mcap").exists() and (out / "mine.txt").read_text() == "keep"
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["0000.mcap", "manifest.jsonl"]
    assert printed.out.count("Total: 1 runs") == 1  # the summary, once
    assert printed.out.count("| grasper |") == 1  # one fault alternative: no repeated table
    assert "campaign: 1/1 run" in printed.err
    # A folder holding an earlier run's manifest is resumed, not refused: nothing to redo.
    log = (out / "runs" / "0000.mcap").read_bytes()
    assert main(["campaign", str(spec), "--out", str(out), "--quiet"]) == 0
    assert (out / "runs" / "0000.mcap").read_bytes() == log
