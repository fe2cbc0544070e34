"""The generated ``hagil_proto.hagil.v1.gesture_service_pb2`` (see ``hagil_service._proto.generate``)."""

from hagil_proto.hagil.v1.gesture_service_pb2 import *  # noqa: F403
