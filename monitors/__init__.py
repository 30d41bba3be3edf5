"""The safety monitor: twin -> features -> (envelope || context -> detector) -> fusion -> alarms.

The runtime is at the top: `Monitor` / `MonitorStream` (monitor.py), `trace` + `fuse`
(trace.py) and their types (types.py). The parts, one subpackage each:

envelope/    the kinematic safety envelope (rules, learned bounds, robot checks)
context/     the context estimator (gesture classifier, priors, calibration)
detect/      the error detectors (gesture-conditioned default, the method's CNN baseline)
alarms/      fusion of the sources into alarm events, the budgeted alarm policy
learn/       recordings, splits, presets, train(), model folders
evaluation/  the evaluation protocol, metrics, safety view, reports, analysis
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "monitor": ["Monitor", "MonitorStream"],
        "trace": ["Trace", "fuse"],
        "types": ["MonitorConfig", "MonitorOutput", "MonitorRun", "Sample"],
        "learn.recording": ["Recording", "load_recordings"],
        "learn.train": ["MonitorBundle", "TrainConfig", "train"],
        "evaluation.evaluate": ["run_protocol"],
    },
)
