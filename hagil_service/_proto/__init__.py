"""Code generated from ``protos/`` (``python -m hagil_service._proto.generate``), checked in.

The generated modules live in ``hagil_service._proto.hagil.v1``; a test fails when they no longer
match the ``.proto`` files, so checking them in cannot drift silently.
"""
