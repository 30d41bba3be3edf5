"""The README's Python quick start runs as written: a model folder trained here (tiny) and a
faulty simulated log sit where the snippet expects them (`models/`, `faulty.mcap`)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from monitors.learn.model_folder import save_bundle
from monitors.learn.recording import from_log, from_trajectory
from monitors.learn.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]


def readme_python() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) == 1, "the README has one Python quick start"
    return blocks[0]


def test_readme_python_quick_start_runs(sim_logs, tmp_path, monkeypatch, capsys):
    faulty = from_log(sim_logs["faulty"], "faulty")
    clean = [from_trajectory(t, f"clean{i}") for i, t in enumerate(sim_logs["clean"])]
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=2, progress=False)
    save_bundle(train([faulty, clean[0]], [clean[1]], cfg), tmp_path / "models")
    shutil.copy(sim_logs["faulty"], tmp_path / "faulty.mcap")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(readme_python(), "README.md", "exec"), scope)
    assert len(scope["traj"].t) == len(faulty.t)
    assert all(a.start >= 0 and a.source in ("envelope", "learned") for a in scope["alarms"])
    assert re.fullmatch(
        r"\d+ alarms; last gesture G\d+, p_unsafe \d\.\d\d\n", capsys.readouterr().out
    )
