"""The `twin` command line: help, robots, fk and its exit codes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from twin.cli import main


def test_help_lists_the_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "robots" in out and "fk" in out


def test_robots_lists_models_with_dof_and_limits(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    for name in ("dvrk_psm", "raven2_left", "raven2_right"):
        assert f"{name}: 6 dof" in out
    assert "outer_insertion" in out and "0.240000" in out


def test_fk_prints_the_golden_pose(capsys):
    assert main(["fk", "dvrk_psm", "0", "0", "0.12", "0", "0", "0"]) == 0
    out = capsys.readouterr().out
    assert "-0.1135" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fk", "dvrk_psm", "0", "0"], "dvrk_psm has 6 joints"),
        (["fk", "raven3", "0"], "unknown robot 'raven3'"),
        (["fk", "dvrk_psm", "0", "0", "nan", "0", "0", "0"], "must be finite"),
    ],
)
def test_bad_input_exits_2_with_one_message(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_console_script_runs():
    res = subprocess.run(
        [sys.executable, "-m", "twin.cli", "fk", "raven2_left", "0.5", "1.5", "0.4", "0", "0", "0"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert "tool_tip in raven2_left base frame" in res.stdout
