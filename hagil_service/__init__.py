"""hagil-service: continual learning of static hand gestures (HAGIL), served over gRPC."""

from hagil_service.common import moved as _moved

__version__ = "0.1.0"
_moved.install()  # the module paths before issue 25's layout still import, with a DeprecationWarning
