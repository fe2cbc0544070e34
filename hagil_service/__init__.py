"""hagil-service: continual learning of static hand gestures (HAGIL), served over gRPC."""

__version__ = "0.1.0"
