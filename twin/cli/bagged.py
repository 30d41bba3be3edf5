"""A ROS bag where a command takes a project log: imported on the fly to a temporary MCAP.

`twin replay` and `twin info` accept a bag directly (docs/rosbag.md): `as_log(path)` yields
the path of a project log, importing a bag (`twin.ros.bag.is_rosbag`) with
`twin.cli.rosbag.import_rosbag` (default arms and fit window) into a temporary folder that is
removed on exit. Also the lines that say which jaw rules a recording skips.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from twin.cli.rosbag import check_lines, import_rosbag
from twin.ros.bag import is_rosbag


@contextmanager
def as_log(path: str | Path) -> Iterator[tuple[Path, dict[str, Any] | None]]:
    """(project log path, the import summary or None when `path` is not a bag)."""
    if not is_rosbag(path):
        yield Path(path), None
        return
    with tempfile.TemporaryDirectory(prefix="twin-bag-") as tmp:
        out = Path(tmp) / (Path(path).name.removesuffix(".bag") + ".mcap")
        yield out, import_rosbag(path, out)


def robot_check_lines(meta: Mapping[str, Any]) -> list[str]:
    """The pose check / tracking lines of an imported recording's `twin.meta`."""
    checks = meta.get("robot_checks")
    if not isinstance(checks, dict) or not checks:
        return []
    lines = ["robot checks (import-rosbag):"]
    for arm, a in checks.items():
        lines += check_lines(arm, a)
    return lines


def jaw_skipped(jaw_known: Mapping[str, bool]) -> list[str]:
    """Arms whose jaw is unknown: a note that their jaw rules and features are skipped."""
    return [
        f"{arm}: jaw unknown (no jaw topic): grasper_range, jump_grasper, gesture_grasper, "
        f"gesture_grasper_change and the grasper feature skipped"
        for arm, known in jaw_known.items()
        if not known
    ]
