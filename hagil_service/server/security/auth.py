"""Bearer-token authentication and role / model-scope authorisation, as a gRPC server interceptor.

Clients send ``authorization: Bearer <token>`` metadata. A call with no, malformed or unknown
credentials ends UNAUTHENTICATED; a known token that lacks the role the method needs, or names a
model outside its scope, ends PERMISSION_DENIED. Which role each method needs is the table
``RULES``; a GestureService method missing from it is refused, so a new RPC is closed until someone
decides who may call it. Health checks stay open (load balancers probe them without a token).

Tokens are compared as SHA-256 digests with ``hmac.compare_digest`` against every configured token
(no early exit), so neither the secret nor which entry matched leaks through timing. Secrets never
appear in logs or status messages; the token's configured ``name`` does.
"""

from __future__ import annotations

import fnmatch
import hashlib
import hmac
import itertools
import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import grpc

from hagil_service.common.errors import InvalidInputError, PermissionDeniedError
from hagil_service.common.status import clip_message
from hagil_service.common.wrapping import Behavior, WrappingInterceptor, wrap_behavior
from hagil_service.config.security import Role, SecuritySettings, TokenSettings

if TYPE_CHECKING:
    from hagil_service.config import HagilSettings

log = logging.getLogger("hagil.security")

DEFAULT_MODEL = "default"
SERVICE = "/hagil.v1.GestureService/"
OPEN_METHODS = frozenset({"/grpc.health.v1.Health/Check", "/grpc.health.v1.Health/Watch"})
AUTH_HEADER = "authorization"


def _model(request: Any) -> tuple[str, ...]:
    return (request.model_id or DEFAULT_MODEL,)


def _add_class_models(request: Any) -> tuple[str, ...]:
    base = (request.base_model_id,) if request.base_model_id else ()
    return (request.model_id or DEFAULT_MODEL, *base)


def _stream_models(first: Any) -> tuple[str, ...]:
    """StreamPredict: the first message's config names the model; a frame first means "default"."""
    if first is not None and first.WhichOneof("kind") == "config":
        return (first.config.model_id or DEFAULT_MODEL,)
    return (DEFAULT_MODEL,)


@dataclass(frozen=True)
class Rule:
    role: Role
    models: Callable[[Any], tuple[str, ...]] | None = None  # model ids a request touches
    first_message: bool = False  # request stream: ``models`` reads the first message
    filter_models: bool = False  # response: keep only the models in the token's scope (ListModels)


RULES: dict[str, Rule] = {
    SERVICE + "Predict": Rule("predict", _model),
    SERVICE + "StreamPredict": Rule("predict", _stream_models, first_message=True),
    SERVICE + "Evaluate": Rule("predict", _model),
    SERVICE + "ListModels": Rule("predict", filter_models=True),
    SERVICE + "ListVersions": Rule("predict", _model),
    SERVICE + "GetVersion": Rule("predict", _model),
    SERVICE + "ListClasses": Rule("predict", _model),
    SERVICE + "DetectHands": Rule("predict", _model),
    SERVICE + "AddClass": Rule("teach", _add_class_models),
    SERVICE + "Rollback": Rule("teach", _model),
    **{
        SERVICE + m: Rule("teach", _model)
        for m in ("RemoveClass", "RenameClass", "MergeClasses", "EraseSubject", "DeleteModel")
    },
    SERVICE + "UpdateClass": Rule("teach", _model),
    SERVICE + "ExportVersion": Rule("teach", _model),
    SERVICE + "GetJob": Rule("teach", _model),
    SERVICE + "ListJobs": Rule("teach", _model),
    SERVICE + "ListExemplars": Rule("teach", _model),
}
"""Role per GestureService method; 'teach' includes everything 'predict' allows."""


@dataclass(frozen=True)
class Principal:
    """Who a valid token belongs to and what it may do."""

    name: str
    roles: frozenset[str]
    scopes: tuple[str, ...] | None  # model id patterns; None: every model

    def has_role(self, role: str) -> bool:
        return role in self.roles or (role == "predict" and "teach" in self.roles)

    def may_use(self, model_id: str) -> bool:
        return self.scopes is None or any(fnmatch.fnmatchcase(model_id, p) for p in self.scopes)


def _digest(secret: str) -> bytes:
    return hashlib.sha256(secret.encode("utf-8")).digest()


class TokenTable:
    """The configured tokens, kept only as digests."""

    def __init__(self, tokens: Iterable[TokenSettings]) -> None:
        self._entries: list[tuple[bytes, Principal]] = []
        for t in tokens:
            digest = _digest(t.secret())
            if any(hmac.compare_digest(digest, d) for d, _ in self._entries):
                raise InvalidInputError(f"token {t.name!r} has the same secret as another token")
            scopes = None if t.models is None else tuple(t.models)
            self._entries.append((digest, Principal(t.name, frozenset(t.roles), scopes)))

    def __len__(self) -> int:
        return len(self._entries)

    def lookup(self, secret: str) -> Principal | None:
        """The principal of ``secret``; every entry is compared, whichever matches."""
        digest = _digest(secret)
        found = None
        for known, principal in self._entries:
            if hmac.compare_digest(digest, known):
                found = principal
        return found


def bearer_token(metadata: Sequence[tuple[str, Any]] | None) -> tuple[str | None, str]:
    """(token, problem) from call metadata; token is None when ``problem`` says why."""
    values = [v for k, v in (metadata or ()) if k.lower() == AUTH_HEADER]
    if not values:
        return None, "missing credentials: send the metadata 'authorization: Bearer <token>'"
    if len(values) > 1:
        return None, "more than one 'authorization' metadata entry"
    value = values[0]
    if isinstance(value, bytes):
        return None, "malformed 'authorization' metadata: expected 'Bearer <token>'"
    scheme, _, token = str(value).strip().partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        return None, "malformed 'authorization' metadata: expected 'Bearer <token>'"
    return token, ""


def _refusal(
    code: grpc.StatusCode, message: str, method: str, who: str
) -> Callable[[Behavior, str], Behavior]:
    def wrap(behavior: Behavior, kind: str) -> Behavior:
        def refuse(request: Any, context: grpc.ServicerContext) -> Any:
            log.info("%s %s from %s: %s", code.name, method, context.peer(), who)
            context.abort(code, message)

        return refuse

    return wrap


class AuthInterceptor(WrappingInterceptor):
    """Authenticates every call but health checks, then applies ``RULES``."""

    def __init__(self, tokens: TokenTable, rules: dict[str, Rule] | None = None) -> None:
        super().__init__()  # cache keys: methods, principals and fixed messages only
        self.tokens = tokens
        self.rules = RULES if rules is None else rules

    def intercept(
        self, handler: grpc.RpcMethodHandler, details: grpc.HandlerCallDetails
    ) -> grpc.RpcMethodHandler:
        method = details.method
        if method in OPEN_METHODS:
            return handler
        token, problem = bearer_token(details.invocation_metadata)
        if token is None:
            return self._refuse(handler, method, grpc.StatusCode.UNAUTHENTICATED, problem, problem)
        principal = self.tokens.lookup(token)
        if principal is None:
            return self._refuse(
                handler, method, grpc.StatusCode.UNAUTHENTICATED, "invalid token", "unknown token"
            )
        rule = self.rules.get(method)
        if rule is None:
            if method.startswith(SERVICE):
                msg = f"{method} has no access rule; it is closed to every token"
                return self._refuse(handler, method, grpc.StatusCode.PERMISSION_DENIED, msg, msg)
            return handler  # e.g. server reflection: any valid token
        if not principal.has_role(rule.role):
            rpc = method.rpartition("/")[2]
            msg = f"token {principal.name!r} may not call {rpc}: it needs the {rule.role!r} role"
            return self._refuse(handler, method, grpc.StatusCode.PERMISSION_DENIED, msg, msg)
        if principal.scopes is None or (rule.models is None and not rule.filter_models):
            return handler
        return self._cache.get(
            (method, principal),
            handler,
            lambda: wrap_behavior(handler, lambda b, kind: self._scoped(b, kind, rule, principal, method)),
        )

    def _refuse(
        self, handler: grpc.RpcMethodHandler, method: str, code: grpc.StatusCode, message: str, who: str
    ) -> grpc.RpcMethodHandler:
        # No deserializer: a refused call never parses its request, so garbage bytes from a caller
        # without credentials end UNAUTHENTICATED, and parsing costs nothing before auth.
        return self._cache.get(
            (method, code, message),
            handler,
            lambda: wrap_behavior(handler, _refusal(code, message, method, who))._replace(
                request_deserializer=None
            ),
        )

    @staticmethod
    def _scoped(behavior: Behavior, kind: str, rule: Rule, principal: Principal, method: str) -> Behavior:
        """Check the models a request names (and filter ListModels) before the handler runs."""

        def deny(context: grpc.ServicerContext, model_id: str) -> None:
            msg = clip_message(f"token {principal.name!r} may not use model {model_id!r}", 300)
            log.info("PERMISSION_DENIED %s from %s: %s", method, context.peer(), msg)
            context.abort(grpc.StatusCode.PERMISSION_DENIED, msg)

        def checked(requests: Iterator[Any], context: grpc.ServicerContext) -> Iterator[Any]:
            # Read lazily, when the handler asks for the first message: the handler bounds how long
            # a caller may keep the stream open without sending it (service.admission).
            first = next(requests, None)
            for model_id in rule.models(first) if rule.models else ():
                if not principal.may_use(model_id):
                    msg = clip_message(f"token {principal.name!r} may not use model {model_id!r}", 300)
                    log.info("PERMISSION_DENIED %s from %s: %s", method, context.peer(), msg)
                    raise PermissionDeniedError(msg)
            yield from itertools.chain(() if first is None else (first,), requests)

        def check(request: Any, context: grpc.ServicerContext) -> Any:
            if rule.first_message:
                return behavior(checked(iter(request), context), context)
            models = rule.models(request) if rule.models else ()
            for model_id in models:
                if not principal.may_use(model_id):
                    deny(context, model_id)
            response = behavior(request, context)
            if rule.filter_models:
                out = type(response)()
                out.CopyFrom(response)
                del out.models[:]
                out.models.extend(m for m in response.models if principal.may_use(m.model_id))
                return out
            return response

        return check


def auth_interceptor(settings: HagilSettings) -> AuthInterceptor | None:
    """Factory for ``service.interceptors``: the interceptor when tokens are configured."""
    security: SecuritySettings = settings.security
    if not security.auth_enabled:
        return None
    table = TokenTable(security.tokens)
    log.info("bearer-token authentication on (%d token(s))", len(table))
    return AuthInterceptor(table)
