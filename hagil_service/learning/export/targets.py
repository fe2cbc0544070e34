"""What runtime an export is meant for: the ONNX opset and IR version the graph may use."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    name: str
    opset: int
    ir_version: int
    description: str


TARGETS = {
    t.name: t
    for t in (
        Target("onnxruntime", 17, 8, "onnxruntime >= 1.13 (desktop, server, ROS 2 nodes); the default"),
        Target("edge", 13, 7, "older or smaller runtimes (onnxruntime >= 1.8, ONNX opset 13)"),
    )
}
DEFAULT_TARGET = "onnxruntime"
