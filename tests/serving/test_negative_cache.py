"""Misses are remembered briefly (issue 22, item 12): Predicts for an unknown model id, or for a
declared model nothing has taught yet, do not query the registry once per call; and a model that
the server next door commits (a second worker or replica on the same registry) is still found."""

from __future__ import annotations

import time

import pytest
from hardening_helpers import hands, running, settings

from hagil_client import NO_RETRY, FailedPreconditionError, HagilClient, NotFoundError

PRECOMPUTED = {"backend": {"name": "precomputed"}}
CALLS = 500


def _counting(srv) -> list[str]:
    """Count the catalogue look-ups a miss makes (``get_model``) on ``srv``'s registry."""
    catalogue = srv.manager.registry.catalogue
    asked: list[str] = []
    real = catalogue.get_model

    def get_model(model_id):
        asked.append(model_id)
        return real(model_id)

    catalogue.get_model = get_model
    return asked


def _found_within(client: HagilClient, model_id: str, seconds: float) -> float:
    t0 = time.monotonic()
    while True:
        try:
            client.predict(landmarks=hands("a", 1), model_id=model_id)
            return time.monotonic() - t0
        except (NotFoundError, FailedPreconditionError):
            if time.monotonic() - t0 > seconds:
                raise
            time.sleep(0.02)


@pytest.mark.parametrize("declared", [False, True], ids=["unknown-id", "declared-untaught"])
def test_misses_make_constant_registry_queries_and_a_commit_next_door_is_found(tmp_path, declared):
    models = {"ghost": {"backend": {"name": "precomputed"}}} if declared else {}
    config = settings(tmp_path, model_defaults=PRECOMPUTED, models=models, registry={"recheck_seconds": 0.5})
    with running(config) as here, running(config) as next_door:
        asked = _counting(here)
        miss = FailedPreconditionError if declared else NotFoundError
        with HagilClient(f"127.0.0.1:{here.port}", retry=NO_RETRY, timeout=30) as client:
            t0 = time.monotonic()
            for _ in range(CALLS):
                with pytest.raises(miss):
                    client.predict(landmarks=hands("a", 1), model_id="ghost")
            spent = time.monotonic() - t0
            allowed = 2 + spent / config.registry.negative_cache_seconds  # one per expiry, not per call
            assert len(asked) <= allowed, f"{len(asked)} registry queries for {CALLS} misses in {spent:.1f} s"
            with HagilClient(f"127.0.0.1:{next_door.port}", retry=NO_RETRY, timeout=60) as other:
                other.add_class({"a": hands("a"), "b": hands("b")}, model_id="ghost")
            # found by the watcher (re-check 0.5 s) or once the remembered miss expires (2 s)
            assert _found_within(client, "ghost", 5.0) < 5.0
