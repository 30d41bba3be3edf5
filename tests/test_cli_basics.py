"""The `twin` command line: help, robots, fk, exit codes, user errors, every flag's help."""

from __future__ import annotations

import argparse
import copy
import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from robots.errors import InputError
from twin.cli import build_parser, main
from twin.cli.args import HelpFormatter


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


# ---------------------------------------------------------------- errors


def _product_modules() -> list[str]:
    root = Path(__file__).resolve().parents[1]
    names = []
    for pkg in ("robots", "twin", "scenarios", "monitors", "viz"):
        for path in sorted((root / pkg).rglob("*.py")):
            if path.name != "__main__.py":
                names.append(".".join(path.relative_to(root).with_suffix("").parts))
    return [n.removesuffix(".__init__") for n in names]


def test_every_user_error_class_derives_from_input_error():
    found = {}
    for name in _product_modules():
        module = importlib.import_module(name)
        for obj in vars(module).values():
            if (
                isinstance(obj, type)
                and issubclass(obj, Exception)
                and obj.__module__ == name
                and obj.__name__.endswith("Error")
            ):
                found[f"{name}.{obj.__name__}"] = obj
    # ViewError: the meshcat server did not start (an OSError the view turns into InputError)
    exempt = {"viz.meshcat_server.ViewError"}
    assert {"monitors.context.markov.MarkovError", "scenarios.block_setup.SimulationError"} <= set(
        found
    )
    bad = [n for n, cls in found.items() if n not in exempt and not issubclass(cls, InputError)]
    assert not bad, f"user errors not deriving from InputError: {bad}"


def test_main_turns_an_input_error_into_one_line_and_exit_2(capsys):
    argv = ["simulate", "--out", "unused", "--rate", "0"]  # refused before anything is written
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("twin simulate: error: --rate")
    assert not Path("unused").exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fk", "dvrk_psm", "0", "0", "0.12", "0", "0", "0", "--jaw", "nan"], "--jaw"),
        (["replay", "x.mcap", "--setup", "foo"], "invalid choice: 'foo'"),
        (["view", "x.mcap", "--setup", "foo"], "invalid choice: 'foo'"),
        (["simulate", "--out", "o", "--task", "suturing"], "invalid choice: 'suturing'"),
        (["simulate", "--out", "o", "--robot", "raven3"], "unknown robot 'raven3'"),
    ],
)
def test_bad_flags_exit_2_with_one_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_one_robot_vocabulary_with_old_spellings():
    p = build_parser()
    assert p.parse_args(["simulate", "--out", "o", "--robot", "dvrk"]).robot == "dvrk_psm"
    assert p.parse_args(["simulate", "--out", "o", "--robot", "dvrk_psm"]).robot == "dvrk_psm"
    assert p.parse_args(["fk", "dvrk", "0"]).robot == "dvrk_psm"


def test_import_jigsaws_on_a_missing_path_says_so(tmp_path, capsys):
    missing = tmp_path / "nope"
    assert main(["import-jigsaws", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert f"no such folder: {missing}" in capsys.readouterr().err


# ---------------------------------------------------------------- the parser


def _walk(parser: argparse.ArgumentParser, path: str = "twin"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{path} {name}")
        elif not isinstance(action, argparse._HelpAction):
            yield path, parser, action


def test_every_option_has_help_and_shows_its_default():
    seen = 0
    for path, parser, action in _walk(build_parser()):
        seen += 1
        where = f"{path} {'/'.join(action.option_strings) or action.dest}"
        # an advanced option's help is what --help-all shows (--help leaves it out)
        action = copy.copy(action)
        action.help = getattr(action, "advanced_help", action.help)
        assert action.help and action.help.strip(), f"{where}: no help text"
        assert action.help != argparse.SUPPRESS, f"{where}: hidden, and not in --help-all"
        shown = parser._get_formatter()._get_help_string(action)
        if action.option_strings and action.default is not None and action.default is not False:
            assert "default" in shown, f"{where}: help does not show the default"
    assert seen > 80
    seed = next(a for a in build_parser()._subparsers._actions[1].choices["simulate"]._actions
                if a.dest == "seed")  # fmt: skip
    assert "(default: 0)" in HelpFormatter(prog="x")._get_help_string(seed) % {"default": 0}


def test_reporting_commands_take_json_and_model_commands_threads():
    subs = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    opts = {
        name: {o for a in p._actions for o in a.option_strings} for name, p in subs.choices.items()
    }
    for cmd in ("robots", "fk", "info", "inject", "simulate", "campaign", "import-jigsaws",
                "train", "evaluate", "replay", "bench"):  # fmt: skip
        assert "--json" in opts[cmd], cmd
    for cmd in ("simulate", "campaign", "import-jigsaws"):
        assert "--quiet" in opts[cmd], cmd
    for cmd in ("train", "evaluate", "replay", "bench", "demo"):
        assert "--threads" in opts[cmd], cmd


def test_robots_and_fk_write_strict_json(tmp_path):
    assert main(["robots", "--json", str(tmp_path / "r.json")]) == 0
    rows = json.loads((tmp_path / "r.json").read_text())["robots"]
    assert {r["name"] for r in rows} >= {"dvrk_psm", "raven2_left"}
    argv = ["fk", "dvrk_psm", "0", "0", "0.12", "0", "0", "0", "--json", str(tmp_path / "f.json")]
    assert main(argv) == 0
    pose = json.loads((tmp_path / "f.json").read_text())["pose"]
    assert len(pose) == 4 and any(abs(v + 0.1135) < 5e-4 for row in pose for v in row)


def test_a_light_command_imports_only_its_group():
    code = (
        "import sys; from twin.cli import main; rc = main(['robots']); "
        "heavy = [m for m in ('torch', 'matplotlib', 'viz', 'monitors', 'scenarios') "
        "if m in sys.modules]; print('HEAVY', heavy); sys.exit(rc)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    assert "HEAVY []" in res.stdout
