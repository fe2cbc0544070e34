"""Every installed strategy through a real server: what a plugin developer does first is swap the
strategy by config (``models.<id>.strategy``), so each must serve every RPC a model has.

AddClass twice, versions (API and CLI), Predict, Evaluate, ExportVersion, and each lifecycle
operation; the open set either has a finite threshold or says it has none, never INTERNAL.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hardening_helpers import epochs, serving_at
from service_helpers import landmarks, requires_landmarks

from hagil_client import HagilClient
from hagil_client.cli import main as client_main
from hagil_client.errors import FailedPreconditionError
from hagil_client.lifecycle import erase_subject, merge_classes, remove_class, rename_class, update_class
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.common.plugins import group_entry_points
from hagil_service.learning.export.runtime import OnnxScorer

pytestmark = [requires_landmarks, pytest.mark.slow]
STRATEGIES = sorted({ep.name for ep in group_entry_points("hagil.strategies")})


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with serving_at(
        tmp_path_factory.mktemp("matrix"),
        training={"workers": 1},
        model_defaults=epochs(8, 5),
        models={f"m-{s}": {"strategy": s} for s in STRATEGIES},
    ) as target:
        yield target


def _threshold_is_honest(open_set: dict) -> None:
    if open_set.get("has_threshold"):
        assert math.isfinite(open_set["threshold"])
    else:
        assert "threshold" not in open_set or open_set["threshold"] == 0.0


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_every_strategy_serves_every_rpc(server, strategy, capsys):
    model = f"m-{strategy}"
    with HagilClient(server) as client:
        first = client.add_class({c: landmarks(c, (1,), 12) for c in "abl"}, model_id=model, subject="alice")
        assert first.strategy == strategy
        _threshold_is_honest(first.open_set)
        second = client.add_class({"y": landmarks("y", (1,), 12)}, model_id=model, subject="bob")
        _threshold_is_honest(second.open_set)
        versions = client.list_versions(model_id=model)
        assert [v.version for v in versions] == [1, 2]
        assert client_main(["--target", server, "versions", "--model", model]) == 0
        assert "Traceback" not in capsys.readouterr().err

        query = np.concatenate([landmarks(c, (5,), 6) for c in "ably"])
        pred = client.predict(landmarks=query, model_id=model)
        assert len(pred.hands) == len(query)
        assert all(0.0 <= h.score <= 1.0 and h.label in "ably" for h in pred.hands)
        assert (
            sum(h.label == c for h, c in zip(pred.hands, "a" * 6 + "b" * 6 + "l" * 6 + "y" * 6, strict=True))
            >= 12
        )
        ev = client.evaluate({c: landmarks(c, (5,), 6) for c in "ably"}, model_id=model)
        assert ev.samples == 24 and ev.correct + ev.unknown <= 24

        reply = client.stub.ExportVersion(pb.ExportVersionRequest(model_id=model), timeout=120)
        out = OnnxScorer(reply.model).run(query)
        names = list(reply.class_names)
        assert [names[i] for i in out["labels"]] == [h.label for h in pred.hands]
        assert np.abs(out["scores"].max(axis=1) - [h.score for h in pred.hands]).max() < 1e-4
        assert out["unknown"].tolist() == [h.unknown for h in pred.hands]

        v = update_class(client, "a", landmarks("a", (2,), 8), model_id=model, subject="carol")
        assert v is not None and v.class_names[-1] == "a"
        _threshold_is_honest(v.open_set)
        for changed in (
            rename_class(client, "b", "bee", model_id=model),
            merge_classes(client, ["l", "y"], "ly", model_id=model),
            remove_class(client, "bee", model_id=model),
        ):
            _threshold_is_honest(changed.open_set)
        if strategy == "joint":  # keeps untagged samples: erasure is refused, and nothing changes
            with pytest.raises(FailedPreconditionError, match="erasure is not supported"):
                erase_subject(client, "carol", model_id=model)
        else:
            erased = erase_subject(client, "carol", model_id=model)
            assert erased.version is None or set(erased.version.class_names) == {"a", "ly"}
        final = client.get_version(model_id=model)
        _threshold_is_honest(final.open_set)
        assert set(final.class_names) == {"a", "ly"}
        assert client.predict(landmarks=query[:3], model_id=model).hands
