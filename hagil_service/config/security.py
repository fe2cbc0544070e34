"""Security settings: bearer tokens with roles and model scopes, TLS / mutual TLS certificate paths.

Kept free of grpc imports so ``hagil_service.config`` stays light. Token secrets are ``SecretStr``
(shown as ``**********`` in reprs and dumps) and are best given indirectly, through ``token_env``
(an environment variable) or ``token_file`` (e.g. a mounted secret), so a config file can be
shared without the secrets in it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator

from hagil_service.common.errors import InvalidInputError

Role = Literal["predict", "teach"]
MIN_TOKEN_CHARS = 16


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TokenSettings(_Section):
    """One bearer token: who holds it (``name``, for logs), what it may do, and on which models."""

    name: str = Field(min_length=1, max_length=64, description="label used in logs instead of the secret")
    token: SecretStr | None = Field(None, description="the secret itself (prefer token_env / token_file)")
    token_env: str | None = Field(None, description="environment variable holding the secret")
    token_file: Path | None = Field(None, description="file holding the secret (surrounding space stripped)")
    roles: list[Role] = Field(
        min_length=1, description="'predict': Predict, StreamPredict, Evaluate, List*, GetVersion; "
        "'teach': AddClass, Rollback (and everything 'predict' may do)",
    )  # fmt: skip
    models: list[str] | None = Field(
        None, description="model ids (shell patterns, e.g. 'robot-*') this token may use; unset: all"
    )

    @model_validator(mode="after")
    def _one_source(self) -> TokenSettings:
        given = [k for k in ("token", "token_env", "token_file") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"token {self.name!r}: set exactly one of token, token_env, token_file "
                f"(got {', '.join(given) or 'none'})"
            )
        return self

    def secret(self) -> str:
        """The token's secret, read now from wherever it is configured; never logged."""
        if self.token is not None:
            value = self.token.get_secret_value()
        elif self.token_env is not None:
            env = os.environ.get(self.token_env)
            if env is None:
                raise InvalidInputError(
                    f"token {self.name!r}: environment variable {self.token_env} is not set"
                )
            value = env
        else:
            assert self.token_file is not None
            try:
                value = self.token_file.read_text(encoding="utf-8")
            except OSError as exc:
                raise InvalidInputError(
                    f"token {self.name!r}: cannot read {self.token_file}: {exc}"
                ) from None
        value = value.strip()
        if len(value) < MIN_TOKEN_CHARS or any(c.isspace() for c in value):
            raise InvalidInputError(
                f"token {self.name!r}: a token must be at least {MIN_TOKEN_CHARS} characters without "
                "spaces (e.g. `python -c 'import secrets; print(secrets.token_urlsafe(32))'`)"
            )
        return value

    @property
    def may_teach(self) -> bool:
        return "teach" in self.roles


class TlsSettings(_Section):
    """Server certificate and key (PEM) turn TLS on; a client CA turns on mutual TLS."""

    cert_file: Path | None = Field(None, description="server certificate chain (PEM)")
    key_file: Path | None = Field(None, description="server private key (PEM)")
    client_ca_file: Path | None = Field(
        None, description="CA bundle (PEM) that client certificates must chain to: mutual TLS"
    )
    require_client_cert: bool = Field(
        True, description="with client_ca_file: refuse clients without a valid certificate"
    )

    @model_validator(mode="after")
    def _pairs(self) -> TlsSettings:
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("tls: set both cert_file and key_file, or neither")
        if self.client_ca_file is not None and self.cert_file is None:
            raise ValueError("tls: client_ca_file (mutual TLS) needs cert_file and key_file as well")
        return self

    @property
    def enabled(self) -> bool:
        return self.cert_file is not None

    @property
    def mutual(self) -> bool:
        return self.client_ca_file is not None and self.require_client_cert


class SecuritySettings(_Section):
    tokens: list[TokenSettings] = Field(
        default_factory=list, description="bearer tokens; none configured means no authentication"
    )
    tls: TlsSettings = Field(default_factory=TlsSettings)
    allow_insecure_no_auth: bool = Field(
        False, description="let the server listen on a non-loopback address without any authentication"
    )

    @model_validator(mode="after")
    def _unique_names(self) -> SecuritySettings:
        names = [t.name for t in self.tokens]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"token names must be unique, repeated: {', '.join(dupes)}")
        return self

    @property
    def auth_enabled(self) -> bool:
        return bool(self.tokens)
