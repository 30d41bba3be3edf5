"""Training targets for the erroneous-gesture detectors from the causal labels.

The method labels the whole gesture in which an error manifests as erroneous, so the part of a
faulty gesture before the fault began, identical to the same part of a fault-free run, would be
taught as erroneous. `training_weights` turns (erroneous, unsafe) into a per-sample target and
weight so that a fault-free prefix is never a training positive (docs/alarms.md):

- "unsafe": the target is `unsafe` (fault onset to the end of the error's gesture), weight 1;
- "masked": the target is the method's `erroneous`, but its samples before the causal fault
  onset (erroneous and not unsafe) get weight 0: neither positive nor negative;
- "method": the method's labels as they are (target `erroneous`, weight 1), for comparison.
"""

from __future__ import annotations

import numpy as np

MODES = ("unsafe", "masked", "method")
# what a training may ask for: a mode, or "auto" (chosen on held-apart data, where it differs)
TARGET_MODES = ("auto", *MODES)


def training_weights(
    erroneous: np.ndarray, unsafe: np.ndarray, mode: str = "masked"
) -> tuple[np.ndarray, np.ndarray]:
    """(target bool [N], weight float [N]) per sample for a detector's loss."""
    err = np.asarray(erroneous, dtype=bool)
    uns = np.asarray(unsafe, dtype=bool)
    if err.shape != uns.shape:
        raise ValueError(f"erroneous {err.shape} and unsafe {uns.shape} differ")
    if mode == "unsafe":
        return uns.copy(), np.ones(len(uns))
    if mode == "masked":
        return err.copy(), np.where(err & ~uns, 0.0, 1.0)
    if mode == "method":
        return err.copy(), np.ones(len(err))
    raise ValueError(f"unknown target mode {mode!r} (one of {', '.join(MODES)})")
