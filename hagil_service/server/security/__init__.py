"""Who may call the service and over what: bearer-token auth, TLS / mutual TLS, the listen policy.

``settings`` (pydantic, no grpc) is what ``hagil_service.config`` embeds; ``auth`` (the interceptor),
``tls`` (credentials) and ``exposure`` (refuse an unauthenticated non-loopback listener) are used by
the server. docs/SECURITY.md describes the configuration.
"""

from hagil_service.config.security import SecuritySettings, TlsSettings, TokenSettings

__all__ = ["SecuritySettings", "TlsSettings", "TokenSettings"]
