"""Feature groups of the error detectors: which of the 19 kinematic variables (and the joints)
a detector sees, batch (`select_features`) and one sample at a time (`select_sample`), and
the causal windows and the 1D-CNN (`CNN`) that reads them.

Groups: C tool position, R rotation matrix, G grasper angle, V linear + angular velocity (all
from `twin.types.Kinematics`), J joint positions (from the Trajectory's joint stream; JIGSAWS
has none).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from robots.errors import InputError
from twin.types import GRIP, KIN_NAMES, OMEGA, POS, ROT, VEL, Kinematics, Trajectory

GROUPS = "CRGVJ"
_KIN_COLUMNS = {
    "C": list(range(POS.start, POS.stop)),
    "R": list(range(ROT.start, ROT.stop)),
    "G": [GRIP],
    "V": list(range(VEL.start, VEL.stop)) + list(range(OMEGA.start, OMEGA.stop)),
}
_KIN_NAMES = {g: [KIN_NAMES[c] for c in cols] for g, cols in _KIN_COLUMNS.items()}


class DetectorError(InputError):
    """Input or a model file the detectors cannot use; the message says which and where."""


def _check_groups(groups: str) -> str:
    bad = sorted(set(groups) - set(GROUPS))
    if bad or not groups:
        raise DetectorError(f"feature groups {groups!r}: use letters of {GROUPS!r} (bad: {bad})")
    return "".join(g for g in GROUPS if g in groups)  # canonical order


def feature_names(groups: str, arms: Sequence[str], n_joints: int = 0) -> list[str]:
    """Column names of `select_features(..., groups, arms)`, e.g. 'left.x', 'right.q3'."""
    groups = _check_groups(groups)
    names = []
    for arm in arms:
        for g in groups:
            cols = [f"q{j + 1}" for j in range(n_joints)] if g == "J" else _KIN_NAMES[g]
            names += [f"{arm}.{c}" for c in cols]
    return names


def select_features(
    kin: Kinematics,
    groups: str = "CRGV",
    arms: Sequence[str] | None = None,
    traj: Trajectory | None = None,
) -> np.ndarray:
    """[N, F] float32 features of the chosen groups, arm by arm (names: `feature_names`).

    Group J takes the joint positions from `traj` (required then: JIGSAWS logs have none).
    """
    groups = _check_groups(groups)
    arms = list(arms or sorted(kin.arms))
    cols = []
    for arm in arms:
        if arm not in kin.arms:
            raise DetectorError(f"kinematics lack arm {arm!r} (have {sorted(kin.arms)})")
        for g in groups:
            if g == "J":
                if traj is None or arm not in traj.arms:
                    raise DetectorError(
                        f"feature group J needs the joint stream of arm {arm!r} "
                        "(JIGSAWS logs have no joints: drop J)"
                    )
                cols.append(np.asarray(traj.arms[arm].q, dtype=float))
            else:
                cols.append(np.asarray(kin.arms[arm])[:, _KIN_COLUMNS[g]])
    return np.concatenate(cols, axis=1).astype(np.float32)


def select_sample(
    kin_by_arm: Mapping[str, np.ndarray],
    groups: str,
    arms: Sequence[str],
    q_by_arm: Mapping[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Streaming twin of `select_features`: one sample's [F] features."""
    groups = _check_groups(groups)
    parts = []
    for arm in arms:
        for g in groups:
            if g == "J":
                if q_by_arm is None or arm not in q_by_arm:
                    raise DetectorError(f"feature group J needs joints of arm {arm!r}")
                parts.append(np.asarray(q_by_arm[arm], dtype=float))
            else:
                parts.append(np.asarray(kin_by_arm[arm])[_KIN_COLUMNS[g]])
    return np.concatenate(parts).astype(np.float32)


def causal_windows(x: np.ndarray, window: int) -> np.ndarray:
    """[N, w, F] windows ending at each sample (stride 1); the first sample pads the start."""
    x = np.asarray(x)
    pad = np.concatenate([np.repeat(x[:1], window - 1, axis=0), x], axis=0)
    return np.lib.stride_tricks.sliding_window_view(pad, window, axis=0).transpose(0, 2, 1)


# ---- the network ---------------------------------------------------------------------------


class CNN(nn.Module):
    """The method's 1D-CNN: two convolutions over time, two dense layers, one logit."""

    def __init__(
        self,
        n_features: int,
        window: int,
        conv: Sequence[int] = (512, 128),
        dense: Sequence[int] = (32, 16),
        kernel_size: int = 3,
        dropout: float = 0.2,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in, length = n_features, window
        for c in conv:
            k = min(kernel_size, length)  # a short window keeps a usable output length
            layers += [nn.Conv1d(c_in, c, k), nn.ReLU()]
            c_in, length = c, length - k + 1
        self.features = nn.Sequential(*layers, nn.Dropout(dropout), nn.Flatten())
        d_in, head = c_in * length, []
        for d in dense:
            head += [nn.Linear(d_in, d), nn.ReLU()]
            d_in = d
        self.head = nn.Sequential(*head, nn.Linear(d_in, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, w, F] -> logits [B]."""
        return self.head(self.features(x.transpose(1, 2))).squeeze(-1)


class _Proba(nn.Module):
    """Wrapper exported to ONNX: windows -> p_unsafe."""

    def __init__(self, net: CNN) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(x))
