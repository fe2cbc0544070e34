"""gRPC plumbing shared by the service, security and observability (no service logic, no torch).

The interceptor base and status-message clipping live here so that auth (security/), metrics
(observability/) and the service's own interceptors share them without importing each other.
"""
