"""Everything that learns or scores, torch and NumPy only, no server: hand features, HagilNet, the
exemplar memory, strategies, the incremental learner, the open set, ONNX export and the shipped
hand-shape embedding."""
