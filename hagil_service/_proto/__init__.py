"""The service's name for the code generated from ``protos/``: ``hagil_service._proto.hagil.v1``.

The generated modules themselves live in the small ``hagil_proto`` package (``clients/hagil_proto``),
shared with the stand-alone client; the modules here stand for them (the same module objects at run
time). ``python -m hagil_service._proto.generate`` writes both, and a test fails when they no longer
match the ``.proto`` files, so checking them in cannot drift silently.
"""
