"""The generated ``hagil_proto.hagil.v1.gesture_service_pb2`` (see ``hagil_service._proto.generate``)."""

import sys as _sys

from hagil_proto.hagil.v1 import gesture_service_pb2 as _generated
from hagil_proto.hagil.v1.gesture_service_pb2 import *  # noqa: F403

# the same module object under both names: one descriptor pool entry, identical classes
_sys.modules[__name__] = _generated
