"""Canonical hand pose (``features.canonical``) as ONNX ops, so an export of a model with
``feature_invariance`` on, or with an embedding (which canonicalises), scores as the service does.

The same arithmetic as ``canonicalize``: wrist to the origin; x flipped where the palm's chirality
(the cross product of index MCP and pinky MCP about the wrist) is negative; the palm axis turned
to point up; coordinates divided by the mean image-plane wrist distance. Only Sub, Mul, Div,
Where, Less, ReduceMean, ReduceL2, Gather, Slice and Concat, all in opset 13.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hagil_service.features.canonical import _EPS, INDEX_MCP, PALM_BASE, PINKY_MCP, WRIST, Invariance
from hagil_service.features.spec import NUM_LANDMARKS

if TYPE_CHECKING:
    from hagil_service.export.graph import ScoreGraph


def _coord(g: ScoreGraph, lm: str, landmark: int | None, axis: int) -> str:
    """lm[:, landmark, axis] kept as N x 1 x 1 (all landmarks, N x 21 x 1, when ``landmark`` is None)."""
    x = lm if landmark is None else g.slice(lm, 1, landmark, landmark + 1)
    return g.slice(x, 2, axis, axis + 1)


def canonical_graph(g: ScoreGraph, lm: str, inv: Invariance, dims: int) -> str:
    """N x 21 x dims landmarks ``lm`` in canonical pose (``lm`` itself when nothing is on)."""
    if not inv.any:
        return lm
    lm = g.op("Sub", lm, g.slice(lm, 1, WRIST, WRIST + 1))
    rest = [_coord(g, lm, None, 2)] if dims == 3 else []
    if inv.mirror:
        ax, ay = _coord(g, lm, INDEX_MCP, 0), _coord(g, lm, INDEX_MCP, 1)
        bx, by = _coord(g, lm, PINKY_MCP, 0), _coord(g, lm, PINKY_MCP, 1)
        cross = g.op("Sub", g.op("Mul", ax, by), g.op("Mul", ay, bx))
        sign = g.op("Where", g.op("Less", cross, g.const(np.float32(0.0))), g.const(np.float32(-1.0)),
                    g.const(np.float32(1.0)))  # fmt: skip
        x = g.op("Mul", _coord(g, lm, None, 0), sign)
        lm = g.op("Concat", x, _coord(g, lm, None, 1), *rest, axis=2)
    if inv.rotation:
        base = g.op("Gather", lm, g.const(list(PALM_BASE)), axis=1)
        v = g.op("ReduceMean", g.slice(base, 2, 0, 2), axes=[1], keepdims=1)  # N x 1 x 2
        norm = g.op("Max", g.op("ReduceL2", v, axes=[2], keepdims=1), g.const(np.float32(_EPS)))
        u = g.op("Div", v, norm)
        ux, uy = g.slice(u, 2, 0, 1), g.slice(u, 2, 1, 2)
        x, y = _coord(g, lm, None, 0), _coord(g, lm, None, 1)
        nx = g.op("Add", g.op("Neg", g.op("Mul", uy, x)), g.op("Mul", ux, y))
        ny = g.op("Sub", g.op("Neg", g.op("Mul", ux, x)), g.op("Mul", uy, y))
        lm = g.op("Concat", nx, ny, *([g.slice(lm, 2, 2, 3)] if dims == 3 else []), axis=2)
    if inv.scale:
        planar = g.slice(g.slice(lm, 1, 1, NUM_LANDMARKS), 2, 0, 2)
        dist = g.op("ReduceL2", planar, axes=[2], keepdims=1)  # N x 20 x 1
        size = g.op("Max", g.op("ReduceMean", dist, axes=[1], keepdims=1), g.const(np.float32(_EPS)))
        lm = g.op("Div", lm, size)
    return lm
