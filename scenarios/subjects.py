"""Per-subject style of the simulated operators (speed, curvature, pauses, grip, tremor).

A `SubjectStyle` is what stays the same across one subject's demonstrations; everything that
changes from one demonstration to the next (block and receptacle positions, exact timing,
the grip on this grasp) is drawn per demonstration around it. Subjects 1 and 2 are fixed
presets (the method's Raven data came from two subjects); subject n > 2 is drawn
deterministically from n, so "S7" is the same person in every run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SubjectStyle:
    """Habits of one operator. Angles in rad, lengths in m, times in s."""

    name: str
    duration_s: float  # mean length of a demonstration
    duration_sd: float  # relative spread of the length between demonstrations
    curvature: float  # via-point offset as a fraction of a move's length
    pause_s: float  # mean pause between moves
    grip_angle: float  # habitual jaw angle when closed on the block (0.15-0.3)
    approach_angle: float  # habitual jaw opening while approaching (0.6-1.0)
    release_angle: float  # habitual jaw opening at release (1.1-1.4)
    jaw_time_s: float  # time to close / open the jaw
    tremor_amplitude: float  # peak physiological tremor at the tool tip (1e-4..3e-4 m)
    tremor_hz: float  # centre frequency of the tremor (8-12 Hz)
    drift_amplitude: float  # slow wandering of the hand at the tool tip (m)
    corrections: float  # mean number of small corrective moves before the grasp
    wrist_sd: float  # spread of the wrist angles from waypoint to waypoint
    lift_height: float  # how high the block is lifted (m)
    # Gesture boundaries as fractions of the demonstration: ends of G12, G2, G6, G5.
    fractions: tuple[float, float, float, float] = (0.14, 0.34, 0.47, 0.72)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fractions"] = list(self.fractions)
        return d


PRESETS = {
    1: SubjectStyle(
        name="S1",
        duration_s=22.0,
        duration_sd=0.08,
        curvature=0.12,
        pause_s=0.25,
        grip_angle=0.20,
        approach_angle=0.75,
        release_angle=1.20,
        jaw_time_s=0.45,
        tremor_amplitude=0.12e-3,
        tremor_hz=9.5,
        drift_amplitude=0.25e-3,
        corrections=1.0,
        wrist_sd=0.10,
        lift_height=0.035,
        fractions=(0.13, 0.33, 0.46, 0.71),
    ),
    2: SubjectStyle(
        name="S2",
        duration_s=29.0,
        duration_sd=0.10,
        curvature=0.22,
        pause_s=0.55,
        grip_angle=0.26,
        approach_angle=0.90,
        release_angle=1.30,
        jaw_time_s=0.7,
        tremor_amplitude=0.22e-3,
        tremor_hz=10.5,
        drift_amplitude=0.4e-3,
        corrections=2.0,
        wrist_sd=0.15,
        lift_height=0.045,
        fractions=(0.15, 0.35, 0.49, 0.73),
    ),
}


def subject_style(subject: int) -> SubjectStyle:
    """Style of subject number `subject` (1-based): a preset, or drawn from the number."""
    if subject < 1:
        raise ValueError(f"subject numbers start at 1, got {subject}")
    if subject in PRESETS:
        return PRESETS[subject]
    rng = np.random.default_rng(np.random.SeedSequence([0x5EB1EC7, subject]))
    u = rng.uniform
    g5_start = u(0.45, 0.50)
    return SubjectStyle(
        name=f"S{subject}",
        duration_s=float(u(18.0, 34.0)),
        duration_sd=float(u(0.06, 0.12)),
        curvature=float(u(0.08, 0.25)),
        pause_s=float(u(0.2, 0.6)),
        grip_angle=float(u(0.17, 0.28)),
        approach_angle=float(u(0.65, 0.95)),
        release_angle=float(u(1.15, 1.35)),
        jaw_time_s=float(u(0.4, 0.8)),
        tremor_amplitude=float(u(0.1e-3, 0.3e-3)),
        tremor_hz=float(u(8.5, 11.5)),
        drift_amplitude=float(u(0.2e-3, 0.5e-3)),
        corrections=float(u(0.5, 2.5)),
        wrist_sd=float(u(0.08, 0.16)),
        lift_height=float(u(0.03, 0.05)),
        fractions=(
            float(u(0.12, 0.16)),
            float(u(0.31, 0.35)),
            float(g5_start),
            float(u(0.70, 0.74)),
        ),
    )
