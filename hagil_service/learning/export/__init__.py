"""Export of a model version to ONNX, for inference without the server (robots, edge devices).

``onnx_export`` builds the graph (``graph`` is the builder strategies write their scoring rule
with), ``runtime`` runs it in onnxruntime, ``targets`` names the runtimes an export can aim at.
Nothing is imported here, so naming a target (the CLI's --help) costs no onnx or torch import.
"""
