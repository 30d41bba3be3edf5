"""Evaluation: the protocol (train per fold, run every setup on held-out data), its metrics,
the safety view of alarms, reports and the distribution analysis.

evaluate.py        run_protocol, evaluate_fold, summarize (twin evaluate)
evaluate_tasks.py  the protocol as independent cluster tasks
metrics.py         the method's metrics on arrays (accuracy, edit, F1@k, AUC, timeliness)
safety_metrics.py  the safety view: runs detected, early, before the fault, false alarms
safety_report.py   that view per setup, for report.md and results.json
report.py          report.md from results.json
analysis.py        the distribution analysis behind the method's design
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "evaluate": ["Evaluation", "run_protocol", "summarize"],
        "report": ["report_markdown"],
        "safety_metrics": ["safety_summary"],
    },
)
