"""``features.canonical`` (mirror, rotation, scale of the hand) written as ONNX ops.

The same steps in the same order as ``canonicalize``: wrist to the origin, x flipped where the
palm's chirality is negative, the palm axis turned up, coordinates divided by the hand's size.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hagil_service.learning.features.canonical import INDEX_MCP, PALM_BASE, PINKY_MCP, WRIST, Invariance
from hagil_service.learning.features.spec import NUM_LANDMARKS

if TYPE_CHECKING:
    from hagil_service.learning.export.graph import ScoreGraph

_EPS = np.float32(1e-6)


def _landmark(g: ScoreGraph, xy: str, index: int) -> tuple[str, str]:
    """(x, y) of one landmark, each N x 1 x 1."""
    point = g.slice(xy, 1, index, index + 1)
    return g.slice(point, 2, 0, 1), g.slice(point, 2, 1, 2)


def canonical_landmarks(g: ScoreGraph, lm: str, dims: int, invariance: Invariance) -> str:
    """N x 21 x ``dims`` landmarks in canonical pose (``lm`` itself when nothing is on)."""
    if not invariance.any:
        return lm
    c = g.op("Sub", lm, g.slice(lm, 1, WRIST, WRIST + 1))
    x, y = g.slice(c, 2, 0, 1), g.slice(c, 2, 1, 2)  # N x 21 x 1 each
    rest = g.slice(c, 2, 2, dims) if dims > 2 else None
    if invariance.mirror:
        xy = g.slice(c, 2, 0, 2)
        ax, ay = _landmark(g, xy, INDEX_MCP)
        bx, by = _landmark(g, xy, PINKY_MCP)
        cross = g.op("Sub", g.op("Mul", ax, by), g.op("Mul", ay, bx))
        sign = g.op("Where", g.op("Less", cross, g.const(np.float32(0.0))), g.const(np.float32(-1.0)),
                    g.const(np.float32(1.0)))  # fmt: skip
        x = g.op("Mul", x, sign)
    if invariance.rotation:
        xy = g.op("Concat", x, y, axis=2)
        base = g.op("Gather", xy, g.const(list(PALM_BASE)), axis=1)
        v = g.op("ReduceMean", base, axes=[1], keepdims=1)  # N x 1 x 2
        norm = g.op("Max", g.op("ReduceL2", v, axes=[2], keepdims=1), g.const(_EPS))
        u = g.op("Div", v, norm)
        ux, uy = g.slice(u, 2, 0, 1), g.slice(u, 2, 1, 2)
        x, y = (
            g.op("Sub", g.op("Mul", ux, y), g.op("Mul", uy, x)),
            g.op("Neg", g.op("Add", g.op("Mul", ux, x), g.op("Mul", uy, y))),
        )
    parts = [x, y] + ([rest] if rest is not None else [])
    c = g.op("Concat", *parts, axis=2)
    if invariance.scale:
        xy = g.slice(g.slice(c, 2, 0, 2), 1, 1, NUM_LANDMARKS)
        size = g.op("ReduceMean", g.op("ReduceL2", xy, axes=[2], keepdims=0), axes=[1], keepdims=1)
        c = g.op("Div", c, g.op("Unsqueeze", g.op("Max", size, g.const(_EPS)), g.const([2])))
    return c


def palm_axis_of(g: ScoreGraph) -> str:
    """N x 2 unit palm axes of the graph's input hands, x flipped by the palm's chirality: the
    ``palm_axis`` the ncm strategy's roll prior compares (plugins/hagil_strategies/ncm.py)."""
    from hagil_service.learning.export.graph import INPUT  # graph.py imports this module

    xy = g.slice(INPUT, 2, 0, 2)
    c = g.op("Sub", xy, g.slice(xy, 1, WRIST, WRIST + 1))
    ax, ay = _landmark(g, c, INDEX_MCP)
    bx, by = _landmark(g, c, PINKY_MCP)
    cross = g.op("Squeeze", g.op("Sub", g.op("Mul", ax, by), g.op("Mul", ay, bx)), g.const([2]))  # N x 1
    sign = g.op("Where", g.op("Less", cross, g.const(np.float32(0.0))), g.const(np.float32(-1.0)),
                g.const(np.float32(1.0)))  # fmt: skip
    v = g.op("ReduceSum", g.op("Gather", c, g.const(list(PALM_BASE)), axis=1), g.const([1]), keepdims=0)
    v = g.op("Concat", g.op("Mul", g.slice(v, 1, 0, 1), sign), g.slice(v, 1, 1, 2), axis=1)  # N x 2
    return g.op("Div", v, g.op("Max", g.op("ReduceL2", v, axes=[1], keepdims=1), g.const(_EPS)))
