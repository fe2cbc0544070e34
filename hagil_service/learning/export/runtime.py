"""Running an exported model with onnxruntime, tuned for one hand at a time on a robot's CPU."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from hagil_service.learning.export.graph import INPUT
from hagil_service.learning.export.onnx_export import LABELS, SCORES, read_metadata


def session_options(threads: int = 1) -> ort.SessionOptions:
    """One intra-op thread, sequential execution, every graph optimisation.

    A gesture model is a few small matrix products: threads cost more to wake than they save
    (measured by `hagil bench export`), and sequential execution skips the parallel executor.
    """
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    return opts


class OnnxScorer:
    """An exported model in onnxruntime: ``scorer.scores(landmarks N x 21 x 3) -> N x C``."""

    def __init__(self, model: bytes | str | Path, threads: int = 1) -> None:
        data = Path(model).read_bytes() if isinstance(model, str | Path) else model
        self.session = ort.InferenceSession(
            data, session_options(threads), providers=["CPUExecutionProvider"]
        )
        self.metadata: dict[str, Any] = read_metadata(data)
        self.class_names: list[str] = list(self.metadata.get("class_names", []))
        self.output_names = [o.name for o in self.session.get_outputs()]

    def run(self, landmarks: np.ndarray) -> dict[str, np.ndarray]:
        """Every output by name, for N x 21 x 3 (or one hand, 21 x 3) float32 landmarks."""
        lm = np.asarray(landmarks, dtype=np.float32)
        if lm.ndim == 2:
            lm = lm[None]
        values = self.session.run(None, {INPUT: lm})
        return dict(zip(self.output_names, values, strict=True))

    def scores(self, landmarks: np.ndarray) -> np.ndarray:
        lm = np.asarray(landmarks, dtype=np.float32)
        return self.session.run([SCORES], {INPUT: lm if lm.ndim == 3 else lm[None]})[0]

    def labels(self, landmarks: np.ndarray) -> np.ndarray:
        return self.run(landmarks)[LABELS]
