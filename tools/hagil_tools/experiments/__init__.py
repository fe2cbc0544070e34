"""The paper's class-incremental protocol, its metrics, and a parallel experiment runner."""

from hagil_tools.experiments.metrics import TaskMetrics, confusion_matrix, summarize_matrix
from hagil_tools.experiments.protocol import Split, SplitConfig, make_split, make_tasks
from hagil_tools.experiments.runner import ExperimentConfig, ExperimentResult, run_experiment, run_single

__all__ = [
    "ExperimentConfig",
    "ExperimentResult",
    "Split",
    "SplitConfig",
    "TaskMetrics",
    "confusion_matrix",
    "make_split",
    "make_tasks",
    "run_experiment",
    "run_single",
    "summarize_matrix",
]
