"""Bearer-token authentication and authorisation on the gRPC path, and the listen policy.

UNAUTHENTICATED for no / malformed / unknown credentials, PERMISSION_DENIED for a valid token with
the wrong role or outside its model scope; rejected calls change nothing; secrets never logged.
"""

from __future__ import annotations

import hmac
import logging
import signal

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hardening_helpers import hands, running, settings

from hagil_client import (
    NO_RETRY,
    HagilClient,
    PermissionDeniedError,
    bearer,
)
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.common.errors import FailedPreconditionError, InvalidInputError
from hagil_service.config.security import SecuritySettings, TokenSettings
from hagil_service.server.security.auth import RULES, SERVICE, TokenTable, bearer_token
from hagil_service.server.security.exposure import check_exposure, is_loopback, split_target

READ = "read-token-0123456789abcdef"
TEACH = "teach-token-0123456789abcdef"
ROBOT = "robot-token-0123456789abcdef"
ROBOT_READ = "robot-read-0123456789abcdef"
SECRETS = (READ, TEACH, ROBOT, ROBOT_READ)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tokens = [
        {"name": "reader", "token": READ, "roles": ["predict"]},
        {"name": "teacher", "token": TEACH, "roles": ["teach"]},
        {"name": "robot", "token_env": "HAGIL_TEST_ROBOT_TOKEN", "roles": ["teach"], "models": ["robot-*"]},
        {"name": "robot-reader", "token": ROBOT_READ, "roles": ["predict"], "models": ["robot-1"]},
    ]
    mp = pytest.MonkeyPatch()
    mp.setenv("HAGIL_TEST_ROBOT_TOKEN", ROBOT)
    config = settings(tmp_path_factory.mktemp("auth"), security={"tokens": tokens})
    with running(config) as srv:
        mp.undo()  # the secret was read at start-up
        with client_for(srv, TEACH) as teacher:
            teacher.add_class({"a": hands("a"), "b": hands("b")})
            teacher.add_class({"a": hands("a"), "b": hands("b")}, model_id="robot-1")
        yield srv


def client_for(srv, token: str | None = None) -> HagilClient:
    return HagilClient(
        f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=30, metadata=bearer(token) if token else ()
    )


def raw_call(srv, method: str, request, metadata=()):
    """Any GestureService method with raw metadata; returns the status code."""
    with grpc.insecure_channel(f"127.0.0.1:{srv.port}") as channel:
        m = pb.DESCRIPTOR.services_by_name["GestureService"].methods_by_name[method]
        out_cls = m.output_type._concrete_class
        ser, de = (lambda r: r.SerializeToString()), out_cls.FromString
        try:
            if m.client_streaming:
                call = channel.stream_stream(SERVICE + method, ser, de)
                list(call(iter([request]), timeout=10, metadata=metadata))
            elif m.server_streaming:
                list(channel.unary_stream(SERVICE + method, ser, de)(request, timeout=10, metadata=metadata))
            else:
                channel.unary_unary(SERVICE + method, ser, de)(request, timeout=10, metadata=metadata)
        except grpc.RpcError as exc:
            return exc.code(), exc.details()
        return grpc.StatusCode.OK, ""


ONE_HAND = pb.LandmarkArray(dims=3, values=hands("a", 1).ravel().tolist())
REQUESTS = {
    "Predict": pb.PredictRequest(landmarks=ONE_HAND),
    "StreamPredict": pb.StreamPredictRequest(frame=pb.VideoFrame(landmarks=ONE_HAND)),
    "AddClass": pb.AddClassRequest(
        classes=[pb.ClassSamples(name="zz", landmarks=pb.LandmarkArray(dims=3, values=hands("zz").ravel()))]
    ),
    "Evaluate": pb.EvaluateRequest(samples=[pb.LabelledSamples(label="a", landmarks=ONE_HAND)]),
    "ListModels": pb.ListModelsRequest(),
    "ListVersions": pb.ListVersionsRequest(),
    "GetVersion": pb.GetVersionRequest(),
    "Rollback": pb.RollbackRequest(version=1),
    "ListClasses": pb.ListClassesRequest(),
    "UpdateClass": pb.UpdateClassRequest(
        samples=pb.ClassSamples(name="a", landmarks=pb.LandmarkArray(dims=3, values=hands("a").ravel()))
    ),
    "RemoveClass": pb.RemoveClassRequest(class_name="a"),
    "RenameClass": pb.RenameClassRequest(class_name="a", new_name="aa"),
    "MergeClasses": pb.MergeClassesRequest(class_names=["a", "b"], into="ab"),
    "EraseSubject": pb.EraseSubjectRequest(subject="someone"),
    "ExportVersion": pb.ExportVersionRequest(),
    "GetJob": pb.GetJobRequest(job_id="0123456789ab"),
    "ListJobs": pb.ListJobsRequest(),
    "DeleteModel": pb.DeleteModelRequest(model_id="robot-1"),
    "DetectHands": pb.DetectHandsRequest(images=[pb.ImageInput(data=b"not an image")]),
    "ListExemplars": pb.ListExemplarsRequest(),
}
LIFECYCLE = ("UpdateClass", "RemoveClass", "RenameClass", "MergeClasses", "EraseSubject", "DeleteModel")
JOBS = ("GetJob", "ListJobs")  # what teaching jobs became: the teach role


def snapshot(srv) -> list[tuple[str, int, int]]:
    return [(m.model_id, m.current_version, m.num_versions) for m in srv.manager.registry.list_models()]


def test_every_rpc_has_a_rule_and_a_request_here():
    names = {m.name for m in pb.DESCRIPTOR.services_by_name["GestureService"].methods}
    assert {SERVICE + n for n in names} == set(RULES)
    assert names == set(REQUESTS)
    teach_only = ("AddClass", "Rollback", "ExportVersion", "ListExemplars", *LIFECYCLE, *JOBS)
    assert {r.role for n, r in RULES.items() if n.endswith(teach_only)} == {"teach"}


@pytest.mark.parametrize(
    ("metadata", "text"),
    [
        ((), "missing credentials"),
        ((("authorization", "Bearer wrong-token-0123456789"),), "invalid token"),
        ((("authorization", f"Basic {READ}"),), "malformed"),
        ((("authorization", "Bearer"),), "malformed"),
        ((("authorization", f"Bearer {READ}"), ("authorization", f"Bearer {TEACH}")), "more than one"),
    ],
)
def test_bad_credentials_are_unauthenticated_on_every_rpc(server, metadata, text):
    before = snapshot(server)
    for method, request in REQUESTS.items():
        code, details = raw_call(server, method, request, metadata)
        assert code == grpc.StatusCode.UNAUTHENTICATED, (method, code, details)
        assert text in details
        assert not any(s in details for s in SECRETS)
    assert snapshot(server) == before


def test_predict_role_reads_but_may_not_teach(server):
    before = snapshot(server)
    with client_for(server, READ) as reader:
        assert reader.predict(landmarks=hands("a", 3, seed=5)).hands[0].label == "a"
        assert [m.model_id for m in reader.list_models()] == ["default", "robot-1"]
        assert reader.list_versions()[-1].version == 1
        assert reader.evaluate({"a": hands("a", 4, seed=6)}).accuracy == 1.0
        frames = list(reader.stream_predict([(hands("b", 1, seed=7)[0], 0)]))
        assert frames[0].hands[0].label == "b"
        with pytest.raises(PermissionDeniedError, match="'reader' may not call AddClass.*'teach' role"):
            reader.add_class({"c": hands("c")})
        with pytest.raises(PermissionDeniedError, match="may not call Rollback"):
            reader.rollback(1)
        for method in (*LIFECYCLE, *JOBS):  # every class-lifecycle and job RPC needs the teach role
            code, details = raw_call(server, method, REQUESTS[method], (("authorization", f"Bearer {READ}"),))
            assert code == grpc.StatusCode.PERMISSION_DENIED and f"may not call {method}" in details
    assert snapshot(server) == before


def test_teach_role_teaches_and_reads(server):
    with client_for(server, TEACH) as teacher:
        record = teacher.add_class({"c": hands("c")}, model_id="scratch")
        assert record.version == 1
        assert teacher.predict(landmarks=hands("c", 1, seed=3), model_id="scratch").hands[0].label == "c"


def test_model_scopes(server):
    with client_for(server, ROBOT) as robot, client_for(server, ROBOT_READ) as robot_reader:
        before = snapshot(server)
        with pytest.raises(PermissionDeniedError, match="'robot' may not use model 'default'"):
            robot.add_class({"c": hands("c")})
        with pytest.raises(PermissionDeniedError, match="may not use model 'default'"):
            robot.add_class({"c": hands("c")}, model_id="robot-9", base_model_id="default")
        with pytest.raises(PermissionDeniedError, match="may not use model 'default'"):
            robot.rollback(1, model_id="default")
        with pytest.raises(PermissionDeniedError):
            robot.predict(landmarks=hands("a", 1))  # model "default"
        with pytest.raises(PermissionDeniedError):  # the first frame names no model: "default"
            list(robot.stream_predict([(hands("a", 1)[0], 0)]))
        with pytest.raises(PermissionDeniedError):
            list(robot_reader.stream_predict([(hands("a", 1)[0], 0)], model_id="robot-2"))
        assert snapshot(server) == before

        assert robot.add_class({"c": hands("c")}, model_id="robot-2").model_id == "robot-2"
        assert robot.predict(landmarks=hands("c", 1), model_id="robot-2").hands[0].label == "c"
        assert {m.model_id for m in robot.list_models()} == {"robot-1", "robot-2"}  # only its scope
        out = list(robot_reader.stream_predict([(hands("a", 1)[0], 0)], model_id="robot-1"))
        assert out[0].hands[0].label == "a"
        assert [m.model_id for m in robot_reader.list_models()] == ["robot-1"]
        with pytest.raises(PermissionDeniedError, match="may not call AddClass"):
            robot_reader.add_class({"d": hands("d")}, model_id="robot-1")


def test_health_is_open_and_reflection_needs_a_token(server):
    with grpc.insecure_channel(f"127.0.0.1:{server.port}") as channel:
        health = health_pb2_grpc.HealthStub(channel)
        assert health.Check(health_pb2.HealthCheckRequest(), timeout=5).status == 1  # SERVING
        from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        ask = reflection_pb2.ServerReflectionRequest(list_services="")

        def first(metadata=()):
            return next(iter(stub.ServerReflectionInfo(iter([ask]), timeout=5, metadata=metadata)))

        with pytest.raises(grpc.RpcError) as info:
            first()
        assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
        names = {s.name for s in first(bearer(READ)).list_services_response.service}
        assert "hagil.v1.GestureService" in names


def test_secrets_are_never_logged(server, caplog):
    caplog.set_level(logging.DEBUG)
    for token in (*SECRETS, "wrong-token-0123456789"):
        for method in ("Predict", "AddClass", "Rollback"):
            raw_call(server, method, REQUESTS[method], bearer(token))
    text = caplog.text
    assert "PERMISSION_DENIED" in text and "UNAUTHENTICATED" in text  # denials are logged...
    assert not any(s in text for s in (*SECRETS, "wrong-token-0123456789"))  # ...without secrets
    assert READ not in repr(server.settings) and READ not in server.settings.model_dump_json()


def test_tokens_compare_every_entry(monkeypatch):
    table = TokenTable(
        [
            TokenSettings(name=f"t{i}", token=f"token-{i}-0123456789abcdef", roles=["predict"])
            for i in range(5)
        ]
    )
    calls = []
    real = hmac.compare_digest
    monkeypatch.setattr(hmac, "compare_digest", lambda a, b: calls.append(1) or real(a, b))
    assert table.lookup("token-0-0123456789abcdef").name == "t0"
    assert len(calls) == 5  # no early exit on the first match
    calls.clear()
    assert table.lookup("nope") is None and len(calls) == 5


def test_bearer_parsing():
    assert bearer_token([("authorization", "bearer  abc ")]) == ("abc", "")
    assert bearer_token([("Authorization", "Bearer abc")])[0] == "abc"
    assert bearer_token([])[0] is None
    assert bearer_token([("authorization", b"Bearer abc")])[0] is None


def test_token_configuration_errors(tmp_path, monkeypatch):
    with pytest.raises(InvalidInputError, match="at least 16 characters"):
        TokenTable([TokenSettings(name="x", token="short", roles=["predict"])])
    with pytest.raises(InvalidInputError, match="HAGIL_NOPE is not set"):
        TokenTable([TokenSettings(name="x", token_env="HAGIL_NOPE", roles=["predict"])])
    with pytest.raises(InvalidInputError, match="same secret"):
        TokenTable([TokenSettings(name=n, token=READ, roles=["predict"]) for n in ("x", "y")])
    with pytest.raises(InvalidInputError, match="exactly one of"):
        settings(tmp_path, security={"tokens": [{"name": "x", "roles": ["predict"]}]})
    with pytest.raises(InvalidInputError, match="unique"):
        settings(tmp_path, security={"tokens": [{"name": "x", "token": READ, "roles": ["predict"]}] * 2})
    with pytest.raises(InvalidInputError, match="roles"):
        settings(tmp_path, security={"tokens": [{"name": "x", "token": READ, "roles": ["admin"]}]})
    secret_file = tmp_path / "token"
    secret_file.write_text(TEACH + "\n")
    assert TokenSettings(name="f", token_file=secret_file, roles=["teach"]).secret() == TEACH
    # Whole token lists from the environment, as JSON.
    monkeypatch.setenv(
        "HAGIL_SECURITY__TOKENS", f'[{{"name": "env", "token": "{READ}", "roles": ["predict"]}}]'
    )
    loaded = settings(tmp_path)
    assert [t.name for t in loaded.security.tokens] == ["env"] and loaded.security.auth_enabled


def test_listen_policy(tmp_path, capsys):
    open_ = SecuritySettings()
    check_exposure("127.0.0.1", open_)
    check_exposure("::1", open_)
    for host in ("0.0.0.0", "::", "[::]", "192.168.1.20", "robot-host"):
        with pytest.raises(FailedPreconditionError, match="refusing to listen"):
            check_exposure(host, open_)
    check_exposure("0.0.0.0", SecuritySettings(allow_insecure_no_auth=True))
    check_exposure("0.0.0.0", SecuritySettings(tokens=[TokenSettings(name="t", token=READ, roles=["teach"])]))

    from hagil_service.cli.main import main

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:  # `hagil serve` refuses before it binds anything
        code = main(["serve", "--host", "0.0.0.0", "--port", "0", "--data-dir", str(tmp_path / "d")])
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert code == 2 and "refusing to listen on '0.0.0.0'" in capsys.readouterr().err


def test_loopback_helpers():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.3.4.5", "::1", "[::1]", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "", "::", "10.0.0.1", "example.com"))
    assert split_target("127.0.0.1:50051") == ("127.0.0.1", 50051)
    assert split_target("[::1]:7") == ("::1", 7)
    with pytest.raises(ValueError):
        split_target("localhost")
