"""Answers are bounded before they are built: each StreamPredict frame as each Predict is, and the
answer bytes all calls build at once (``limits.max_answer_bytes_in_flight``)."""

from __future__ import annotations

import threading

import pytest
from hardening_helpers import hands, running, settings

from hagil_client import NO_RETRY, HagilClient, ResourceExhaustedError
from hagil_service.common.errors import ResourceExhaustedError as CoreResourceExhausted
from hagil_service.serving.limits.answer_budget import AnswerBudget

PRECOMPUTED = {"backend": {"name": "precomputed"}}
NAMES = [f"{i:03d}" + "x" * 125 for i in range(10)]  # 128-character class names


def client_of(srv) -> HagilClient:
    return HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=30)


def test_a_stream_frame_is_bounded_before_its_answer_is_built(tmp_path):
    config = settings(
        tmp_path,
        limits={"max_message_bytes": 256 * 1024, "max_hands_per_frame": 1000},
        model_defaults=PRECOMPUTED,
    )
    with running(config) as srv, client_of(srv) as client:
        client.add_class({n: hands(n, 6) for n in NAMES})
        many = hands(NAMES[0], 400, seed=1)
        built = []
        predict = srv.manager.predictor.predict_landmarks
        srv.manager.predictor.predict_landmarks = lambda *a, **k: built.append(1) or predict(*a, **k)
        with pytest.raises(ResourceExhaustedError, match=r"frame 0.*response would be about .* send at most"):
            list(client.stream_predict([many], top_k=10))
        assert not built  # refused before any work
        frames = list(client.stream_predict([many[:100]], top_k=10))  # what the message says fits
        assert len(frames[0].hands) == 100


def test_a_stream_frame_holds_a_bounded_number_of_hands(tmp_path):
    config = settings(tmp_path, limits={"max_hands_per_frame": 4}, model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a"), "b": hands("b")})
        with pytest.raises(
            ResourceExhaustedError, match=r"frame 1 holds 5 hands.*limits.max_hands_per_frame"
        ):
            list(client.stream_predict([hands("a", 4), hands("a", 5)], smoothing_window=30))
        assert len(list(client.stream_predict([hands("a", 4)] * 3, smoothing_window=30))[-1].hands) == 4


def test_answer_bytes_in_flight_are_bounded_across_calls(tmp_path):
    config = settings(tmp_path, limits={"max_answer_bytes_in_flight": 64 * 1024}, model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        client.add_class({n: hands(n, 6) for n in NAMES})
        rows = hands(NAMES[1], 40, seed=2)
        held = srv.servicer.answers.hold(60 * 1024)  # other calls' answers being built
        held.__enter__()
        try:
            with pytest.raises(
                ResourceExhaustedError, match=r"being built.*max_answer_bytes_in_flight.*retry"
            ):
                client.predict(landmarks=rows, top_k=10)
            with pytest.raises(ResourceExhaustedError, match=r"max_answer_bytes_in_flight"):
                list(client.stream_predict([rows[:4]], top_k=10))
        finally:
            held.__exit__(None, None, None)
        assert len(client.predict(landmarks=rows, top_k=10).hands) == 40
        assert srv.servicer.answers.in_flight == 0  # every reservation given back


def test_the_answer_budget_admits_what_fits_and_gives_it_back():
    budget = AnswerBudget(1000)
    entered = threading.Event()
    release = threading.Event()

    def hold(n: int) -> None:
        with budget.hold(n):
            entered.set()
            release.wait(10)

    t = threading.Thread(target=hold, args=(600,))
    t.start()
    assert entered.wait(10)
    with pytest.raises(CoreResourceExhausted, match=r"MiB while .* MiB of answers are being built"):
        budget.hold(500).__enter__()
    with budget.hold(400):  # what is left fits
        assert budget.in_flight == 1000
    release.set()
    t.join(10)
    assert budget.in_flight == 0 and budget.refused == 1
    with pytest.raises(CoreResourceExhausted):  # one answer over the whole budget never fits
        budget.hold(1001).__enter__()
