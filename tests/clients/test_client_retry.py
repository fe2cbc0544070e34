"""HagilClient's retries (gRPC's retryPolicy): UNAVAILABLE is retried (within the deadline), other
codes are not, and AddClass is never resent once the server has accepted the job."""

from __future__ import annotations

import json
from concurrent import futures

import grpc
import numpy as np
import pytest

from hagil_client import (
    NO_RETRY,
    DeadlineExceededError,
    HagilClient,
    HagilRpcError,
    InvalidArgumentError,
    RetryPolicy,
    UnavailableError,
)
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

FAST = RetryPolicy(max_attempts=4, initial_backoff=0.01, max_backoff=0.02)


class Flaky(pb_grpc.GestureServiceServicer):
    """Fails the first ``fail`` calls of each method with UNAVAILABLE."""

    def __init__(self, fail: int) -> None:
        self.fail = fail
        self.calls: dict[str, int] = {}

    def _count(self, name: str) -> int:
        self.calls[name] = self.calls.get(name, 0) + 1
        return self.calls[name]

    def Predict(self, request, context):
        if self._count("Predict") <= self.fail:
            context.abort(grpc.StatusCode.UNAVAILABLE, "warming up")
        return pb.PredictResponse(model_id=request.model_id, model_version=3)

    def ListModels(self, request, context):
        self._count("ListModels")
        context.abort(grpc.StatusCode.INVALID_ARGUMENT, "no")

    def AddClass(self, request, context):
        n = self._count("AddClass")
        if n <= self.fail:
            context.abort(grpc.StatusCode.UNAVAILABLE, "draining")
        yield pb.AddClassProgress(stage=pb.AddClassProgress.QUEUED, job_id=f"job{n}")
        context.abort(grpc.StatusCode.UNAVAILABLE, "shutting down mid-job")


@pytest.fixture
def fake():
    servicer = Flaky(fail=2)
    server = grpc.server(futures.ThreadPoolExecutor(4))
    pb_grpc.add_GestureServiceServicer_to_server(servicer, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    yield servicer, f"127.0.0.1:{port}"
    server.stop(0)


def test_unavailable_is_retried_until_it_works(fake):
    servicer, target = fake
    with HagilClient(target, retry=FAST) as client:
        assert client.predict(landmarks=np.zeros((21, 2))).model_version == 3
    assert servicer.calls["Predict"] == 3


def test_retries_stop_at_max_attempts(fake):
    servicer, target = fake
    servicer.fail = 100
    with HagilClient(target, retry=FAST) as client, pytest.raises(UnavailableError, match="warming up"):
        client.predict(landmarks=np.zeros((21, 2)))
    assert servicer.calls["Predict"] == FAST.max_attempts


def test_other_codes_are_not_retried(fake):
    servicer, target = fake
    with HagilClient(target, retry=FAST) as client, pytest.raises(InvalidArgumentError):
        client.list_models()
    assert servicer.calls["ListModels"] == 1


def test_add_class_is_not_resent_after_the_job_was_accepted(fake):
    servicer, target = fake
    with HagilClient(target, retry=FAST) as client:
        stream = client.add_class_stream({"a": np.zeros((2, 21, 2))})
        first = next(stream)
        assert first.stage == "queued" and first.job_id == "job3"  # attempts 1 and 2 were refused
        with pytest.raises(UnavailableError, match="mid-job"):
            next(stream)
    assert servicer.calls["AddClass"] == 3


def test_the_deadline_stops_retries_before_the_attempts_run_out(fake):
    servicer, target = fake
    servicer.fail = 100
    slow = RetryPolicy(max_attempts=5, initial_backoff=1.0, max_backoff=3.0)
    with HagilClient(target, retry=slow, timeout=0.5) as client, pytest.raises(HagilRpcError) as err:
        client.predict(landmarks=np.zeros((21, 2)))
    assert isinstance(err.value, UnavailableError | DeadlineExceededError)
    assert 1 <= servicer.calls["Predict"] < slow.max_attempts


def test_no_server_is_unavailable():
    with HagilClient("127.0.0.1:1", retry=FAST, timeout=5.0) as client, pytest.raises(UnavailableError):
        client.list_models()


def test_the_policy_is_grpcs_service_config():
    config = json.loads(FAST.service_config())["methodConfig"][0]
    assert {"service": "hagil.v1.GestureService"} in config["name"]
    assert config["retryPolicy"] == {
        "maxAttempts": 4,
        "initialBackoff": "0.010000s",
        "maxBackoff": "0.020000s",
        "backoffMultiplier": 2.0,
        "retryableStatusCodes": ["UNAVAILABLE"],
    }
    assert "retryPolicy" not in json.loads(NO_RETRY.service_config())["methodConfig"][0]
