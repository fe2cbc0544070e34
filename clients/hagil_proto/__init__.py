"""Code generated from ``protos/`` (``python -m hagil_service._proto.generate``), checked in.

The generated modules live in ``hagil_proto.hagil.v1`` (``gesture_service_pb2``, its ``.pyi`` and
``gesture_service_pb2_grpc``). This small package is what both the client (``hagil-client``,
``clients/pyproject.toml``) and the service use, so the client needs no part of the service; the
service's ``hagil_service._proto.hagil.v1`` modules stand for these. A test fails when they no
longer match the ``.proto`` files, so checking them in cannot drift silently.
"""
