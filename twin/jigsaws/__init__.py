"""JIGSAWS: a task folder's trials read into the twin's types, and joint streams for them.

task.py             JigsawsTask, JigsawsTrial, read_task, folds, write_log
files.py            the plain-text files (kinematics, transcriptions, meta)
error_labels.py     executional-error labels in their two formats
reconstruct.py      recorded tool poses -> a joint stream that drives the twin
reconstruct_fit.py  the base fit of that reconstruction (casadi + ipopt)
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "task": ["JigsawsTask", "JigsawsTrial", "read_task", "read_trial", "write_log"],
        "files": ["JigsawsError"],
        "reconstruct": ["reconstruct_trial"],
    },
)
