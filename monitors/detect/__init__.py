"""Error detectors: is the current gesture being performed erroneously?

shared_training.py  GestureDetector: the default detector, one model shared by all gestures
                    and conditioned on the gesture (fit_gesture_detector)
shared_detector.py  its model: a logistic score with per-gesture calibration
detector_inputs.py  the detector's inputs: causal "since the gesture began" features
targets.py          training targets from the causal labels
baseline_cnn.py     the method's per-gesture 1D-CNN library and the non-context baseline
feature_groups.py   the CNNs' feature groups (C, R, G, V, J) and windows
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "shared_training": ["GestureDetector", "fit_gesture_detector"],
        "shared_detector": ["SharedDetector"],
        "detector_inputs": ["GestureFeatureConfig", "gesture_features"],
        "targets": ["training_weights"],
        "baseline_cnn": ["ErrorDetectors"],
    },
)
