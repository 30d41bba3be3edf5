"""`twin replay --out`: input frames copied byte for byte, tool poses at --pose-rate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import scenarios
from monitors.monitor import tick_mask
from twin.cli import main
from twin.logs import JOINT_STATES, iter_payloads, read_log

LIBRARY = Path(scenarios.__file__).parent / "library"


@pytest.fixture(scope="module")
def faulty(sim_logs) -> Path:
    return sim_logs["faulty"]


def test_frames_are_copied_verbatim_and_poses_follow_the_rate(faulty, tmp_path):
    out = tmp_path / "out.mcap"
    assert (
        main(["replay", str(faulty), "--fast", "--quiet", "--out", str(out), "--pose-rate", "10"])
        == 0
    )
    src, log = read_log(faulty), read_log(out)
    assert [d for _, d in iter_payloads(out, [JOINT_STATES])] == [
        d for _, d in iter_payloads(faulty, [JOINT_STATES])
    ]
    want = src.t[tick_mask(src.t, 10.0)]
    assert 100 < len(want) < 200  # 10 Hz of a 12 s log at 100 Hz, not every sample
    for arm in ("left", "right"):
        np.testing.assert_allclose(log.tool_poses[arm][0], want, atol=1e-9)  # ns stamps
    np.testing.assert_array_equal(log.gesture, src.gesture)
    np.testing.assert_array_equal(log.erroneous, src.erroneous)
    np.testing.assert_array_equal(log.fault, src.fault)


def test_pose_rate_all_writes_every_sample_and_bad_rates_exit_2(faulty, tmp_path, capsys):
    out = tmp_path / "all.mcap"
    assert (
        main(["replay", str(faulty), "--fast", "--quiet", "--out", str(out), "--pose-rate", "all"])
        == 0
    )
    assert read_log(out).topics["/robot/left/tool_pose"] == len(read_log(faulty).t)
    assert main(["replay", str(faulty), "--fast", "--pose-rate", "-5"]) == 2
    assert "--pose-rate" in capsys.readouterr().err
