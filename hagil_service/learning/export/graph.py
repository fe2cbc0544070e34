"""A small builder for the exported ONNX graph, handed to a strategy's ``export_scores`` hook.

The builder owns the parts every model shares (the feature transform and HagilNet's folded body
and head) and offers a few ops by name, so a strategy writes its scoring rule in a handful of
lines without knowing ONNX's protobuf types. Node and tensor names are numbered in the order
they are made, so the same learner always gives the same graph, byte for byte.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from onnx import NodeProto, TensorProto, helper, numpy_helper

from hagil_service.learning.export.canonical import canonical_landmarks
from hagil_service.learning.features import FeatureExtractor, FeatureSpec
from hagil_service.learning.features.spec import NUM_LANDMARKS, WRIST
from hagil_service.learning.nn import HagilNet

INPUT = "landmarks"
"""Graph input: N x 21 x 3 float32, MediaPipe's image-normalised (x, y, z)."""


class ScoreGraph:
    """Nodes and constants of one export, built in order; ``tensor`` names are returned by each op."""

    def __init__(
        self,
        spec: FeatureSpec,
        net: HagilNet,
        embedding_layers: list[tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        self.spec = spec
        self.net = net
        self.embedding_layers = embedding_layers or []
        """A frozen embedding's folded layers (W^T, b; ReLU after each), between features and body."""
        self.nodes: list[NodeProto] = []
        self.initializers: list[TensorProto] = []
        self._count = 0
        self._body_layers, self._head = net.numpy_layers()
        self._features: str | None = None
        self._penultimate: str | None = None
        self._logits: str | None = None

    # ----- generic ops ---------------------------------------------------------------------------
    def _name(self, what: str) -> str:
        self._count += 1
        return f"{what}_{self._count}"

    def const(self, value: np.ndarray | np.generic | float | list[int], what: str = "const") -> str:
        """A constant tensor (float values become float32, integer lists int64)."""
        if isinstance(value, list):
            arr = np.asarray(value, dtype=np.int64)
        else:
            arr = np.asarray(value)
            arr = arr.astype(np.int64 if np.issubdtype(arr.dtype, np.integer) else np.float32)
        name = self._name(what)
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def op(
        self,
        op_type: str,
        *inputs: str,
        what: str | None = None,
        output: str | None = None,
        unused_outputs: int = 0,
        **attrs: Any,
    ) -> str:
        """Append one node and return the name of its first output (``output``, or numbered).

        ``unused_outputs``: further outputs the op has but the graph ignores (TopK's indices).
        """
        out = output or self._name(what or op_type.lower())
        outs = [out, *(f"{out}_{i}" for i in range(1, 1 + unused_outputs))]
        self.nodes.append(helper.make_node(op_type, list(inputs), outs, name=f"n_{out}", **attrs))
        return out

    def slice(self, x: str, axis: int, start: int, end: int) -> str:
        return self.op("Slice", x, self.const([start]), self.const([end]), self.const([axis]))

    def linear(self, x: str, weight_t: np.ndarray, bias: np.ndarray | None = None, what: str = "fc") -> str:
        """x @ W^T (+ b) for a 2-D x."""
        if bias is None:
            return self.op("MatMul", x, self.const(weight_t, what + "_w"), what=what)
        return self.op("Gemm", x, self.const(weight_t, what + "_w"), self.const(bias, what + "_b"), what=what)

    def softmax(self, x: str) -> str:
        return self.op("Softmax", x, axis=1, what="softmax")

    def l2_normalize(self, x: str, eps: float = 1e-12) -> str:
        """Rows divided by max(||row||, eps), as ``F.normalize`` and the NumPy scorers do."""
        norm = self.op("ReduceL2", x, axes=[1], keepdims=1)
        return self.op("Div", x, self.op("Max", norm, self.const(np.float32(eps))))

    def relu_layers(self, x: str, layers: Sequence[tuple[np.ndarray, np.ndarray | None]], what: str) -> str:
        """``x`` through linear layers with a ReLU after each, named ``what`` 0, 1, ..."""
        for i, (weight_t, bias) in enumerate(layers):
            x = self.op("Relu", self.linear(x, weight_t, bias, what=f"{what}{i}"))
        return x

    # ----- shared parts --------------------------------------------------------------------------
    def features(self) -> str:
        """The body's input: the feature spec as one matrix product plus grouped norms (and, frozen, the
        embedding's layers on top)."""
        if self._features is None:
            self._features = self.relu_layers(self._build_features(), self.embedding_layers, "embedding")
        return self._features

    def penultimate(self) -> str:
        """HagilNet's eval-mode body (batch norm folded): what NEM and known-ness scores work on."""
        if self._penultimate is None:
            self._penultimate = self.relu_layers(self.features(), self._body_layers, "body")
        return self._penultimate

    def logits(self) -> str:
        """The classifier head over every class learned."""
        if self._logits is None:
            if self._head is None:
                raise ValueError("the network has no classes yet")
            self._logits = self.linear(self.penultimate(), self._head[0], self._head[1], what="head")
        return self._logits

    def features_of(self, spec: FeatureSpec) -> str:
        """N x spec.size features of another spec (the open-set prior's space), or the shared ones."""
        shared = spec == self.spec and not self.embedding_layers  # frozen: features() is the embedding
        return self.features() if shared else self._build_features(spec)

    def _build_features(self, spec: FeatureSpec | None = None) -> str:
        spec = spec or self.spec
        d = spec.dims
        lm = canonical_landmarks(self, self.slice(INPUT, 2, 0, d), d, spec.invariance)
        if spec.normalization == "scale":
            wrist = self.slice(lm, 1, WRIST, WRIST + 1)
            centred = self.slice(self.op("Sub", lm, wrist), 1, 1, NUM_LANDMARKS)
            dist = self.op("ReduceL2", centred, axes=[2], keepdims=0)  # N x 20 wrist distances
            scale = self.op(
                "Max", self.op("ReduceMean", dist, axes=[1], keepdims=1), self.const(np.float32(1e-6))
            )
            lm = self.op("Div", lm, self.op("Unsqueeze", scale, self.const([2])))
        flat = self.op("Reshape", lm, self.const([-1, NUM_LANDMARKS * d]))
        plan = FeatureExtractor(spec).plan()
        lin = self.op("MatMul", flat, self.const(plan.matrix, "feature_matrix"), what="linear_features")
        pieces: list[tuple[int, str]] = []
        for offset, width, out in plan.linear_slices:
            pieces.append((out, self.slice(lin, 1, offset, offset + width)))
        for offset, width, out in plan.norm_slices:
            block = self.op(
                "Reshape", self.slice(lin, 1, offset, offset + width), self.const([0, width // d, d])
            )
            squares = self.op("Mul", block, block)
            summed = self.op("ReduceSum", squares, self.const([2]), keepdims=0)
            pieces.append((out, self.op("Sqrt", summed)))
        ordered = [name for _, name in sorted(pieces)]
        return ordered[0] if len(ordered) == 1 else self.op("Concat", *ordered, axis=1, what="features")
