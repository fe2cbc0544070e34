"""GestureService over HTTP/JSON: each call is forwarded to the running gRPC server.

The HTTP handler turns ``POST /v1/<Method>`` with a body in protobuf's JSON mapping into the method's
request message and calls the server over a loopback channel with the caller's ``Authorization``
header as ``authorization`` metadata. Every interceptor (authentication, roles, model scopes,
deadlines, limits, metrics) and every handler therefore runs unchanged: there is no second
implementation to drift. A gRPC status comes back as an HTTP status and a ``google.rpc.Status``-shaped
JSON body, as grpc-gateway maps them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import grpc
from google.protobuf import json_format
from google.protobuf.message import Message

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

SERVICE = pb.DESCRIPTOR.services_by_name["GestureService"]
PREFIX = "/" + SERVICE.full_name + "/"
# grpc-gateway's mapping of status codes to HTTP (runtime/errors.go HTTPStatusFromCode)
HTTP_STATUS = {
    grpc.StatusCode.OK: 200,
    grpc.StatusCode.CANCELLED: 499,
    grpc.StatusCode.UNKNOWN: 500,
    grpc.StatusCode.INVALID_ARGUMENT: 400,
    grpc.StatusCode.DEADLINE_EXCEEDED: 504,
    grpc.StatusCode.NOT_FOUND: 404,
    grpc.StatusCode.ALREADY_EXISTS: 409,
    grpc.StatusCode.PERMISSION_DENIED: 403,
    grpc.StatusCode.RESOURCE_EXHAUSTED: 429,
    grpc.StatusCode.FAILED_PRECONDITION: 400,
    grpc.StatusCode.ABORTED: 409,
    grpc.StatusCode.OUT_OF_RANGE: 400,
    grpc.StatusCode.UNIMPLEMENTED: 501,
    grpc.StatusCode.INTERNAL: 500,
    grpc.StatusCode.UNAVAILABLE: 503,
    grpc.StatusCode.DATA_LOSS: 500,
    grpc.StatusCode.UNAUTHENTICATED: 401,
}


class GatewayError(Exception):
    """A call that ended with a non-OK status, before or at the server."""

    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message

    @property
    def http_status(self) -> int:
        return HTTP_STATUS.get(self.code, 500)

    def body(self) -> dict[str, Any]:
        """``google.rpc.Status`` in JSON: numeric code, message, no details."""
        return {"code": self.code.value[0], "message": self.message, "details": []}

    @classmethod
    def of(cls, exc: grpc.RpcError) -> GatewayError:
        code = exc.code() if hasattr(exc, "code") else grpc.StatusCode.UNKNOWN
        return cls(code or grpc.StatusCode.UNKNOWN, (exc.details() if hasattr(exc, "details") else "") or "")


@dataclass(frozen=True)
class MethodInfo:
    name: str
    request: type[Message]
    response: type[Message]
    client_streaming: bool
    server_streaming: bool


METHODS: dict[str, MethodInfo] = {
    m.name: MethodInfo(
        m.name,
        getattr(pb, m.input_type.name),
        getattr(pb, m.output_type.name),
        m.client_streaming,
        m.server_streaming,
    )
    for m in SERVICE.methods
}


def to_json(message: Message) -> dict[str, Any]:
    """Protobuf's JSON mapping (lowerCamelCase names, 64-bit integers as strings, bytes as base64)."""
    return json_format.MessageToDict(message)


def _reject_constant(name: str) -> float:
    raise ValueError(f'{name} is not JSON (protobuf\'s JSON mapping spells it as a string, "{name}")')


Step = tuple[str, int | None]


def _take_floats(data: Any, desc: Any, path: tuple[Step, ...], out: list[Any]) -> None:
    """Pop plain-number lists of repeated float fields out of ``data`` (recorded in ``out``).

    json_format converts a repeated float element by element (about 7 us each): a request of 100k
    landmark rows would cost minutes of CPU. Lists of plain numbers are set in one ``extend`` instead;
    anything else (strings such as "NaN", a wrong type) is left to json_format and its messages."""
    if not isinstance(data, dict):
        return
    for field in desc.fields:
        key = field.json_name if field.json_name in data else field.name
        if key not in data:
            continue
        value = data[key]
        repeated = field.is_repeated
        if field.message_type is not None and field.message_type.GetOptions().map_entry:
            continue
        if repeated and field.type in (field.TYPE_FLOAT, field.TYPE_DOUBLE) and isinstance(value, list):
            if all(type(v) in (int, float) for v in value):
                out.append((path, field.name, data.pop(key)))
        elif field.message_type is not None and field.message_type.full_name.startswith("hagil."):
            if repeated and isinstance(value, list):
                for i, item in enumerate(value):
                    _take_floats(item, field.message_type, (*path, (field.name, i)), out)
            elif not repeated:
                _take_floats(value, field.message_type, (*path, (field.name, None)), out)


def parse(message_type: type[Message], body: bytes) -> Message:
    """The request message of a JSON body (empty: the empty message); INVALID_ARGUMENT if malformed."""
    message = message_type()
    if not body.strip():
        return message
    try:
        data = json.loads(body.decode("utf-8"), parse_constant=_reject_constant)
        floats: list[Any] = []
        _take_floats(data, message.DESCRIPTOR, (), floats)
        json_format.ParseDict(data, message)
        for path, name, values in floats:
            target: Any = message
            for step, index in path:
                target = getattr(target, step) if index is None else getattr(target, step)[index]
            getattr(target, name).extend(values)
    except (json_format.ParseError, ValueError, TypeError, RecursionError) as exc:
        raise GatewayError(
            grpc.StatusCode.INVALID_ARGUMENT, f"request body is not a valid {message_type.__name__}: {exc}"
        ) from None
    return message


def metadata_of(authorization: str | None) -> tuple[tuple[str, str], ...]:
    return (("authorization", authorization),) if authorization else ()


class Gateway:
    """Callables for every GestureService method on one channel to the server."""

    def __init__(self, target: str, max_message_bytes: int, timeout_s: float = 300.0) -> None:
        self.channel = grpc.insecure_channel(
            target,
            options=[
                ("grpc.max_receive_message_length", max_message_bytes),
                ("grpc.max_send_message_length", max_message_bytes),
            ],
        )
        self.timeout_s = timeout_s
        self._calls: dict[str, Any] = {}
        for info in METHODS.values():
            path, ser, de = PREFIX + info.name, info.request.SerializeToString, info.response.FromString
            if info.client_streaming:
                self._calls[info.name] = self.channel.stream_stream(path, ser, de)
            elif info.server_streaming:
                self._calls[info.name] = self.channel.unary_stream(path, ser, de)
            else:
                self._calls[info.name] = self.channel.unary_unary(path, ser, de)

    def close(self) -> None:
        self.channel.close()

    def unary(self, method: str, request: Message, authorization: str | None) -> Message:
        try:
            return self._calls[method](request, timeout=self.timeout_s, metadata=metadata_of(authorization))
        except grpc.RpcError as exc:
            raise GatewayError.of(exc) from None

    def server_stream(self, method: str, request: Message, authorization: str | None) -> Any:
        """The call (an iterator of responses that ``cancel()`` ends)."""
        return self._calls[method](request, timeout=self.timeout_s * 12, metadata=metadata_of(authorization))

    def bidi(
        self, method: str, requests: Iterator[Message], authorization: str | None, timeout_s: float
    ) -> Any:
        return self._calls[method](requests, timeout=timeout_s, metadata=metadata_of(authorization))
