"""The service's calls and answers as plain Python objects: what the servicer converts to and from
protobuf, what the serving parts pass around, and what observers are told (no gRPC, no torch).

Its own package so that service/, observability/ and lifecycle code can all name these types
without importing one another.
"""
