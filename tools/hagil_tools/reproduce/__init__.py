"""`hagil reproduce`: the paper's tables and figures on the shipped real data.

One module per experiment (features, regularisation, architecture, exemplars, epochs, ablation,
asl, timing), a shared runner that trains every distinct configuration once in one process pool,
and writers for JSON, markdown tables and PNG figures. docs/RESULTS.md discusses the outputs.
"""

from hagil_tools.reproduce.base import Experiment, ExperimentOutput, Settings, Variant
from hagil_tools.reproduce.suite import DEFAULT_DATASETS_DIR, EXPERIMENTS, SuiteResult, run_suite

__all__ = [
    "DEFAULT_DATASETS_DIR",
    "EXPERIMENTS",
    "Experiment",
    "ExperimentOutput",
    "Settings",
    "SuiteResult",
    "Variant",
    "run_suite",
]
