"""The console's HTTP/JSON API with a plain HTTP client: every route against no token, a wrong
token, the wrong role and an out-of-scope model; the browser defences (CSRF, Host, CSP, no inline
script, nothing from elsewhere); bounds (body size, connections, stream sessions); the mapping."""

from __future__ import annotations

import http.client
import json
import re
import socket
import time

import grpc
import pytest
from console_helpers import CSRF, PHOTOS, bearer, console_server, http_call
from hardening_helpers import hands, settings

from hagil_client import NO_RETRY, HagilClient
from hagil_client import bearer as grpc_bearer
from hagil_service.server.console.gateway import HTTP_STATUS, METHODS
from hagil_service.server.console.web import load_assets

READ = "api-read-0123456789abcdef"
TEACH = "api-teach-0123456789abcdef"
ROBOT_READ = "api-robot-read-0123456789abcdef"
ROBOT_TEACH = "api-robot-teach-0123456789abcdef"
WRONG = "api-wrong-0123456789abcdef"


def lm(cls: str, n: int = 12) -> dict:
    return {"dims": 3, "values": hands(cls, n).ravel().tolist()}


def request_for(method: str, model: str) -> dict:
    """A valid JSON request of every GestureService method, naming ``model``."""
    one = lm("a", 1)
    return {
        "Predict": {"modelId": model, "landmarks": one},
        "StreamPredict": {"modelId": model},
        "AddClass": {"modelId": model, "classes": [{"name": "zz", "landmarks": lm("zz")}]},
        "Evaluate": {"modelId": model, "samples": [{"label": "a", "landmarks": one}]},
        "ListModels": {},
        "ListVersions": {"modelId": model},
        "GetVersion": {"modelId": model},
        "Rollback": {"modelId": model, "version": "1"},
        "ListClasses": {"modelId": model},
        "UpdateClass": {"modelId": model, "samples": {"name": "a", "landmarks": lm("a")}},
        "RemoveClass": {"modelId": model, "className": "a"},
        "RenameClass": {"modelId": model, "className": "a", "newName": "aa"},
        "MergeClasses": {"modelId": model, "classNames": ["a", "b"], "into": "ab"},
        "EraseSubject": {"modelId": model, "subject": "someone"},
        "ExportVersion": {"modelId": model},
        "GetJob": {"modelId": model, "jobId": "0123456789ab"},
        "ListJobs": {"modelId": model},
        "DetectHands": {"modelId": model, "images": [{"data": "bm90IGFuIGltYWdl"}]},
        "ListExemplars": {"modelId": model},
        "DeleteModel": {"modelId": model, "confirm": model},
    }[method]


TEACH_ONLY = {n for n in METHODS if n in (
    "AddClass", "Rollback", "UpdateClass", "RemoveClass", "RenameClass", "MergeClasses", "EraseSubject",
    "ExportVersion", "GetJob", "ListJobs", "ListExemplars", "DeleteModel",
)}  # fmt: skip


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    tokens = [
        {"name": "reader", "token": READ, "roles": ["predict"]},
        {"name": "teacher", "token": TEACH, "roles": ["teach"]},
        {"name": "robot-reader", "token": ROBOT_READ, "roles": ["predict"], "models": ["robot-1"]},
        {"name": "robot-teacher", "token": ROBOT_TEACH, "roles": ["teach"], "models": ["robot-*"]},
    ]
    config = settings(
        tmp_path_factory.mktemp("console-api"), server={"console_port": 0}, security={"tokens": tokens}
    )
    with console_server(config) as (srv, port):
        with HagilClient(
            f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60, metadata=grpc_bearer(TEACH)
        ) as c:
            c.add_class({"a": hands("a"), "b": hands("b")})
            c.add_class({"a": hands("a"), "b": hands("b")}, model_id="robot-1")
        yield srv, port


def snapshot(srv) -> list[tuple[str, int, int]]:
    return [(m.model_id, m.current_version, m.num_versions) for m in srv.manager.registry.list_models()]


def api(port: int, method: str, body: dict, token: str | None) -> tuple[int, object]:
    """One call of ``method``; StreamPredict: open, then one frame (where its status comes)."""
    if method != "StreamPredict":
        status, out, _ = http_call(port, "/v1/" + method, body, bearer(token))
        return status, out
    status, out, _ = http_call(port, "/v1/StreamPredict", body, bearer(token))
    if status != 200:
        return status, out
    sid = out["streamId"]
    status, out, _ = http_call(port, f"/v1/StreamPredict/{sid}", {"landmarks": lm("a", 1)}, bearer(token))
    http_call(port, f"/v1/StreamPredict/{sid}", None, bearer(token), method="DELETE")
    return status, out


def test_every_method_has_a_route_here():
    assert set(METHODS) == {m for m in METHODS if request_for(m, "x") is not None}


CASES = [
    *((m, None, 401, "missing credentials") for m in sorted(METHODS)),
    *((m, WRONG, 401, "invalid token") for m in sorted(METHODS)),
    *((m, READ, 403, "needs the 'teach' role") for m in sorted(TEACH_ONLY)),  # the wrong role
    *((m, ROBOT_READ, 403, "may not use model") for m in sorted(set(METHODS) - TEACH_ONLY)),  # scope
    *((m, ROBOT_TEACH, 403, "may not use model") for m in sorted(TEACH_ONLY)),
]
CASE_NAMES = {
    None: "no-token", WRONG: "wrong-token", READ: "wrong-role", ROBOT_READ: "out-of-scope",
    ROBOT_TEACH: "out-of-scope",
}  # fmt: skip


@pytest.mark.parametrize(
    ("method", "who", "status", "text"), CASES, ids=[f"{CASE_NAMES[c[1]]}-{c[0]}" for c in CASES]
)
def test_refused_calls_get_their_status_and_change_nothing(console, method, who, status, text):
    srv, port = console
    if who in (ROBOT_READ, ROBOT_TEACH) and method == "ListModels":
        got, out = api(port, method, {}, who)  # no model in the request: the answer is filtered
        assert got == 200 and [m["modelId"] for m in out["models"]] == ["robot-1"]
        return
    before = snapshot(srv)
    got, out = api(port, method, request_for(method, "default"), who)
    assert got == status, out
    assert out["code"] == (16 if status == 401 else 7)
    assert text in out["message"], out
    assert snapshot(srv) == before


@pytest.mark.parametrize("method", sorted(METHODS))
def test_allowed_calls_pass_the_checks(console, method):
    """The token with the role and scope gets past authentication and authorisation (the handler's
    own answer: success, or e.g. NOT_FOUND for the made-up job id)."""
    srv, port = console
    token, model = (ROBOT_TEACH, "robot-1") if method in TEACH_ONLY else (ROBOT_READ, "robot-1")
    if method == "DeleteModel":  # in scope, but absent: the handler's NOT_FOUND, robot-1 stays for the rest
        model = "robot-absent"
    got, out = api(port, method, request_for(method, model), token)
    assert got not in (401, 403), out
    if method == "DeleteModel":
        assert got == 404, out


def test_token_in_the_url_is_not_a_credential(console):
    _, port = console
    for path in (f"/v1/ListModels?token={TEACH}", f"/v1/ListModels?access_token={TEACH}"):
        status, out, _ = http_call(port, path, {})
        assert status == 401, out


@pytest.mark.parametrize(
    ("headers", "text"),
    [
        ({"X-Hagil-CSRF": ""}, "X-Hagil-CSRF"),
        ({"Origin": "http://evil.example"}, "Origin"),
        ({"Sec-Fetch-Site": "cross-site"}, "cross-site"),
        ({"Host": "evil.example"}, "Host"),
        ({"Content-Type": "text/plain"}, "application/json"),
    ],
)
def test_cross_site_requests_are_refused_before_any_call(console, headers, text):
    srv, port = console
    before = snapshot(srv)
    body = request_for("Rollback", "default")
    status, out, _ = http_call(port, "/v1/Rollback", body, {**bearer(TEACH), **headers})
    assert status in (400, 403) and text in out["message"], out
    assert snapshot(srv) == before


def test_same_origin_page_calls_pass(console):
    _, port = console
    origin = {"Origin": f"http://127.0.0.1:{port}", "Sec-Fetch-Site": "same-origin"}
    status, out, _ = http_call(port, "/v1/ListModels", {}, {**bearer(READ), **origin})
    assert status == 200 and {m["modelId"] for m in out["models"]} == {"default", "robot-1"}


def test_pages_are_static_with_a_strict_policy_and_nothing_from_elsewhere(console):
    _, port = console
    assets = load_assets()
    assert {"/", "/static/js/app.js", "/static/console.css"} <= set(assets)
    for path, (data, _) in assets.items():
        status, _, resp = http_call(port, path, method="GET")
        assert status == 200, path
        csp = resp.getheader("Content-Security-Policy")
        assert "default-src 'self'" in csp and "script-src 'self'" in csp and "unsafe" not in csp
        assert resp.getheader("X-Content-Type-Options") == "nosniff"
        text = data.decode("utf-8")
        assert not re.search(r"https?://", text), f"{path} names another site"
        if path.endswith(".js"):  # names from the server (class names) are text, never markup
            assert not re.search(
                r"innerHTML|outerHTML|insertAdjacentHTML|document\.write|\beval\(|new Function", text
            )
        if path.endswith(".html"):
            assert not re.search(r"<script(?![^>]*\bsrc=)", text), "inline script"
            assert not re.search(r"\son[a-z]+\s*=", text), "inline event handler"
    status, out, resp = http_call(port, "/v1/ListModels", method="GET")
    assert status == 404 and resp.getheader("Content-Security-Policy")
    status, out, _ = http_call(port, "/static/../config.py", method="GET")
    assert status == 404


def test_assets_ship_as_package_data():
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    patterns = globs["hagil_service.server.console"]
    static = root / "hagil_service" / "server" / "console"
    files = [p.relative_to(static) for p in (static / "static").rglob("*") if p.is_file()]
    assert files and all(any(f.match(p) for p in patterns) for f in files), (files, patterns)


def test_malformed_and_oversized_bodies(console):
    _, port = console
    status, out, _ = http_call(port, "/v1/Predict", raw=b"{not json", headers=bearer(READ))
    assert status == 400 and "not a valid PredictRequest" in out["message"]
    status, out, _ = http_call(port, "/v1/Predict", {"bogus": 1}, bearer(READ))
    assert status == 400 and "bogus" in out["message"]
    status, out, _ = http_call(
        port, "/v1/Predict", raw=b'{"landmarks": {"values": [NaN]}}', headers=bearer(READ)
    )
    assert status == 400 and "NaN" in out["message"]
    status, out, _ = http_call(port, "/v1/NoSuchMethod", {}, bearer(READ))
    assert status == 404 and "NoSuchMethod" in out["message"]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:  # a body beyond the limit
        s.sendall(b"POST /v1/Predict HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                  b"X-Hagil-CSRF: 1\r\nContent-Length: 999999999999\r\n\r\n")  # fmt: skip
        answer = b""
        while b"the limit is" not in answer and (chunk := s.recv(4096)):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 429") and b"the limit is" in answer, answer


def test_grpc_statuses_map_to_http_as_grpc_gateway(console):
    _, port = console
    status, out, _ = http_call(port, "/v1/GetVersion", {"modelId": "default", "version": "99"}, bearer(READ))
    assert status == HTTP_STATUS[grpc.StatusCode.NOT_FOUND] == 404 and out["code"] == 5
    status, out, _ = http_call(port, "/v1/Predict", {"modelId": "default"}, bearer(READ))
    assert status == 400 and out["code"] == 3 and "neither images nor landmarks" in out["message"]


def test_add_class_streams_ndjson_and_predict_answers_in_the_json_mapping(console):
    srv, port = console
    body = {
        "modelId": "ndjson",
        "classes": [{"name": "a", "landmarks": lm("a")}, {"name": "b", "landmarks": lm("b")}],
    }
    status, events, resp = http_call(port, "/v1/AddClass", body, bearer(TEACH))
    assert status == 200 and resp.getheader("Content-Type") == "application/x-ndjson"
    stages = [e["result"]["stage"] for e in events]
    assert stages[0] == "QUEUED" and stages[-1] == "COMMITTED"
    assert events[-1]["result"]["version"]["classNames"] == ["a", "b"]
    status, out, _ = http_call(
        port, "/v1/Predict", {"modelId": "ndjson", "landmarks": lm("b", 1)}, bearer(READ)
    )
    assert status == 200 and out["modelVersion"] == "1" and out["hands"][0]["label"] == "b"


def test_stream_sessions_keep_hysteresis_belong_to_their_token_and_are_bounded(console):
    srv, port = console
    status, out, _ = http_call(
        port, "/v1/StreamPredict", {"modelId": "default", "holdFrames": 3}, bearer(READ)
    )
    sid = out["streamId"]
    labels = []
    for cls in ("a", "a", "b", "b", "b"):
        status, frame, _ = http_call(
            port, f"/v1/StreamPredict/{sid}", {"landmarks": lm(cls, 1)}, bearer(READ)
        )
        assert status == 200, frame
        labels.append(frame["hands"][0]["label"])
    assert labels == ["a", "a", "a", "a", "b"]  # b only once it has been the frame's label 3 times
    status, out, _ = http_call(port, f"/v1/StreamPredict/{sid}", {"landmarks": lm("a", 1)}, bearer(TEACH))
    assert status == 404  # another token's stream: not found
    for who in (None, WRONG, TEACH):  # nor can another caller end it
        status, out, _ = http_call(port, f"/v1/StreamPredict/{sid}", None, bearer(who), method="DELETE")
        assert status == 404, out
    status, out, _ = http_call(
        port, f"/v1/StreamPredict/{sid}", None, {**bearer(READ), "X-Hagil-CSRF": ""}, method="DELETE"
    )
    assert status == 403 and "CSRF" in out["message"]
    status, frame, _ = http_call(port, f"/v1/StreamPredict/{sid}", {"landmarks": lm("b", 1)}, bearer(READ))
    assert status == 200 and frame["hands"][0]["label"] == "b"  # still open for its owner
    status, out, _ = http_call(port, f"/v1/StreamPredict/{sid}", None, bearer(READ), method="DELETE")
    assert status == 200
    status, out, _ = http_call(port, f"/v1/StreamPredict/{sid}", {"landmarks": lm("a", 1)}, bearer(READ))
    assert status == 404


def test_detect_hands_and_exemplars_over_json(console):
    import base64

    _, port = console
    photo = sorted((PHOTOS / "a").glob("hand1_*"))[0].read_bytes()
    body = {"modelId": "not-yet", "images": [{"data": base64.b64encode(photo).decode()}, {"data": "eHh4"}]}
    status, out, _ = http_call(port, "/v1/DetectHands", body, bearer(READ))
    assert status == 200, out
    assert len(out["hands"]) == 1 and len(out["hands"][0]["landmarks"]["values"]) == 63
    assert "label" not in out["hands"][0] and out["imagesUnreadable"][0]["inputIndex"] == 1
    status, out, _ = http_call(port, "/v1/ListExemplars", {"modelId": "default", "limit": 3}, bearer(TEACH))
    assert status == 200 and [c["name"] for c in out["classes"]] == ["a", "b"]
    assert all(len(c["landmarks"]["values"]) == 3 * 63 and int(c["total"]) >= 3 for c in out["classes"])
    status, out, _ = http_call(port, "/v1/ListExemplars", {"modelId": "default", "limit": 101}, bearer(TEACH))
    assert status == 400 and "101" in out["message"]
    status, out, _ = http_call(port, "/v1/ListExemplars", {"classNames": ["zz"]}, bearer(TEACH))
    assert status == 404 and "zz" in out["message"]


def test_connections_beyond_the_cap_get_503(tmp_path):
    from hagil_service.server.console import service

    config = settings(tmp_path, server={"console_port": 0})
    cap = service.MAX_CONNECTIONS
    with console_server(config) as (_, port):
        held = [socket.create_connection(("127.0.0.1", port), timeout=10) for _ in range(cap)]
        try:
            deadline = time.monotonic() + 30
            while True:  # the held connections take their slots once accepted
                with socket.create_connection(("127.0.0.1", port), timeout=10) as extra:
                    extra.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    head = extra.recv(64)
                if head.startswith(b"HTTP/1.1 503") or time.monotonic() > deadline:
                    break
            assert head.startswith(b"HTTP/1.1 503"), head
        finally:
            for s in held:
                s.close()
        deadline = time.monotonic() + 30
        while (status := http_call(port, "/", method="GET")[0]) != 200 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert status == 200


def test_console_is_off_by_default_and_follows_the_listen_policy(tmp_path):
    from hagil_service.common.errors import FailedPreconditionError
    from hagil_service.config import load_settings
    from hagil_service.server.console.service import ConsoleService
    from hagil_service.server.server import HagilServer

    assert load_settings(None).server.console_port is None
    config = settings(tmp_path, server={"console_port": 0, "console_host": "0.0.0.0"})
    with pytest.raises(FailedPreconditionError, match="without authentication"):
        ConsoleService(HagilServer(config))
    assert json.dumps(CSRF)  # the header the page sends


def test_hagil_serve_console_port_serves_the_console_and_names_it_in_the_port_file(tmp_path):
    from service_helpers import ServerProcess, write_config

    config = write_config(
        tmp_path / "serve.yaml",
        {"server": {"console_port": 0}, "storage": {"data_dir": str(tmp_path / "data")}},
    )
    srv = ServerProcess(config, tmp_path / "serve.log").start()
    try:
        port = json.loads(srv.port_file.read_text())["console_port"]
        status, page, resp = http_call(port, "/", method="GET")
        assert status == 200 and "<title>hagil console</title>" in page
        status, out, _ = http_call(port, "/v1/ListModels", {})
        assert status == 200 and out == {}  # no model yet, no auth on loopback
    finally:
        assert srv.stop() == 0


def test_with_tls_the_console_speaks_https_and_asks_for_client_certificates(tmp_path):
    import ssl

    from hardening_helpers import make_pki

    pki = make_pki(tmp_path / "pki")
    tls = {"cert_file": pki.server_cert, "key_file": pki.server_key, "client_ca_file": pki.ca}
    config = settings(tmp_path, server={"console_port": 0}, security={"tls": tls})
    with console_server(config) as (_, port):
        ctx = ssl.create_default_context(cafile=str(pki.ca))
        ctx.load_cert_chain(str(pki.client_cert), str(pki.client_key))
        conn = http.client.HTTPSConnection("localhost", port, context=ctx, timeout=30)
        conn.request("POST", "/v1/ListModels", b"{}", {"Content-Type": "application/json", **CSRF})
        resp = conn.getresponse()
        assert resp.status == 200 and json.loads(resp.read()) == {}
        conn.close()
        no_cert = ssl.create_default_context(cafile=str(pki.ca))
        with pytest.raises((ssl.SSLError, ConnectionError, OSError)):  # mutual TLS: no certificate, no call
            conn = http.client.HTTPSConnection("localhost", port, context=no_cert, timeout=30)
            conn.request("POST", "/v1/ListModels", b"{}", {"Content-Type": "application/json", **CSRF})
            conn.getresponse().read()
        with pytest.raises((http.client.HTTPException, ConnectionError, OSError)):  # no plaintext
            http_call(port, "/v1/ListModels", {})
