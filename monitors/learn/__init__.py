"""Learning a monitor: recordings, splits, presets, training and model folders.

recording.py     Recording: what the monitor trains and is judged on, from any source
splits.py        LOSO / LOUO / k-fold splits by source demonstration
presets.py       the best measured settings per kind of data, chosen from the data
train.py         train(fit, val, config) -> MonitorBundle
operating_points.py  the alarm levels per setup, chosen on validation recordings
model_folder.py  model folders: monitor.json plus weights, never unpickled
model_fit.py     does a model fit the data, and which recordings has it seen
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "recording": ["DataError", "Recording", "load_recordings", "read_recording"],
        "splits": ["folds", "validation_split"],
        "presets": ["Preset"],
        "train": ["MonitorBundle", "TrainConfig", "TrainError", "train"],
        "model_folder": ["ModelError", "load_bundle", "save_bundle"],
    },
)
