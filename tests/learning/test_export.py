"""ONNX export: onnxruntime gives the server's scores on real hands, deterministically, with metadata."""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from hardening_helpers import epochs, running, settings
from service_helpers import LANDMARKS, requires_landmarks

from hagil_client import HagilClient
from hagil_service.cli.main import main
from hagil_service.common.errors import ExportNotSupportedError, FailedPreconditionError, InvalidInputError
from hagil_service.learning.export.onnx_export import export_learner, export_version, read_metadata
from hagil_service.learning.export.runtime import OnnxScorer
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.nn import HagilNet, NetConfig
from hagil_service.learning.openset.scores import temper
from hagil_service.learning.strategies import Strategy
from hagil_service.registry import ModelRegistry

STRATEGIES = ("icarl", "il2m", "lwf", "joint", "finetune", "ncm")
FIRST, SECOND = [str(c) for c in "0123abcd"], ["e", "f", "g", "h"]
PARITY = 1e-5


def real_hands() -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    with np.load(LANDMARKS, allow_pickle=False) as z:
        return z["landmarks"], z["labels"], [str(c) for c in z["class_names"]], z["subjects"]


def task(names: list[str]) -> dict[str, np.ndarray]:
    lm, labels, classes, subjects = real_hands()
    return {n: lm[(labels == classes.index(n)) & (subjects <= 2)][:30] for n in names}


def synthetic(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.2, 0.8, size=(1, 21, 3)).astype(np.float32)
    return (base + rng.normal(0, 0.05, size=(n, 21, 3))).astype(np.float32)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A real server that taught one model per built-in strategy, two tasks each, from real hands."""
    tmp = tmp_path_factory.mktemp("export")
    config = settings(
        tmp,
        model_defaults=epochs(15, 8),
        models={f"m-{s}": {"strategy": s} for s in STRATEGIES},
    )
    with running(config) as server, HagilClient(f"127.0.0.1:{server.port}", timeout=600) as client:
        for s in STRATEGIES:
            client.add_class({n: v for n, v in task(FIRST).items()}, model_id=f"m-{s}")
            client.add_class({n: v for n, v in task(SECOND).items()}, model_id=f"m-{s}")
        yield client, tmp / "data"


@requires_landmarks
@pytest.mark.slow
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_onnxruntime_matches_the_servers_predict_on_2000_real_hands(served, strategy):
    client, data_dir = served
    with contextlib.closing(ModelRegistry.open(data_dir)) as registry:
        blob, record = export_version(registry, f"m-{strategy}")
        learner = IncrementalLearner.from_bytes(registry.read_artifact(record))
    assert record.version == 2 and learner.class_names == FIRST + SECOND
    hands = real_hands()[0][:2000]
    onnx_out = OnnxScorer(blob).run(hands)
    onnx_scores, onnx_labels = onnx_out["scores"], onnx_out["labels"]
    assert onnx_scores.shape == (2000, 12) and onnx_scores.dtype == np.float32

    numpy_scores = learner.scores(hands)  # the learner's own path (NumPy, or torch for IL2M)
    assert np.abs(onnx_scores - numpy_scores).max() <= PARITY
    assert np.array_equal(onnx_labels, numpy_scores.argmax(axis=1))

    reply = client.predict(landmarks=hands, model_id=f"m-{strategy}", top_k=12)
    assert reply.model_version == 2 and len(reply.hands) == 2000
    order = {n: i for i, n in enumerate(learner.class_names)}
    grpc_scores = np.zeros_like(onnx_scores)
    for i, hand in enumerate(reply.hands):
        for label, score in hand.top_k:
            grpc_scores[i, order[label]] = score
    assert np.abs(onnx_scores - grpc_scores).max() <= PARITY
    assert [learner.class_names[i] for i in onnx_labels] == [h.label for h in reply.hands]

    # The open-set known-ness is the second output; its threshold (the version's calibration) is in
    # the metadata, and the hands it calls unknown are the server's except within rounding of the
    # threshold (Mahalanobis sums squares in the thousands: float32 rounding is relative to those).
    meta = read_metadata(blob)
    calibration = record.extra["open_set"]
    assert (
        meta["knownness_kind"]
        == calibration["kind"]
        == ("energy" if strategy in ("lwf", "finetune", "joint") else "prior-cosine")  # service default
    )
    assert float(meta["unknown_threshold"]) == calibration["threshold"]
    known = learner.knownness(hands)
    tol = 1e-5 * max(1.0, float(np.abs(known).max()))  # float32 rounding of terms of that size
    assert np.abs(onnx_out["knownness"] - known).max() <= tol
    unknown = learner.predict(hands, open_set=True).unknown
    differ = (onnx_out["knownness"] < float(meta["unknown_threshold"])) != unknown
    assert np.all(np.abs(known[differ] - float(meta["unknown_threshold"])) <= tol)
    if strategy in (
        "icarl",
        "il2m",
        "ncm",
    ):  # calibrated on exemplars: some untaught Massey signs are unknown
        assert 0 < unknown.sum() < len(hands)

    # The strategy's own rule is what was exported, not a plain softmax of the head.
    with torch.no_grad():
        head = torch.softmax(learner.net(torch.from_numpy(learner.extractor(hands))), dim=1).numpy()
    head = temper(head, learner.temperature)  # the version's fitted temperature, as Predict answers
    if strategy in ("icarl", "il2m", "ncm"):
        assert np.abs(onnx_scores - head).max() > 1e-3
        if strategy == "il2m":  # rows whose top class is new get old-class scores rectified
            assert learner.strategy.num_old == 8 and (head.argmax(axis=1) >= 8).sum() > 100
    else:
        assert np.abs(onnx_scores - head).max() <= PARITY


def _export(data_dir: Path, model: str, out: Path, *flags: str) -> int:
    """``hagil export`` of ``model`` from the registry in ``data_dir`` to ``out``; its exit code."""
    return main(["export", "--data-dir", str(data_dir), "--model", model, *flags, "--out", str(out)])


@requires_landmarks
@pytest.mark.slow
def test_export_is_deterministic_and_carries_the_versions_metadata(served, tmp_path):
    _, data_dir = served
    out = tmp_path / "icarl.onnx"
    assert _export(data_dir, "m-icarl", out, "--format", "onnx") == 0
    again = tmp_path / "again.onnx"
    assert _export(data_dir, "m-icarl", again, "--version", "2") == 0
    assert out.read_bytes() == again.read_bytes()
    with contextlib.closing(ModelRegistry.open(data_dir)) as registry:
        v1, r1 = export_version(registry, "m-icarl", 1)
        record = registry.get("m-icarl", 2)
    assert v1 != out.read_bytes()
    meta = read_metadata(out.read_bytes())
    assert meta["class_names"] == FIRST + SECOND and read_metadata(v1)["class_names"] == FIRST
    assert meta["model_id"] == "m-icarl" and meta["version"] == "2" and r1.version == 1
    assert meta["content_hash"] == record.content_hash and meta["content_hash"].startswith("sha256:")
    assert meta["feature_spec"] == {
        "parts": ["AllEuclidean", "WristDiff", "AllDiff"],
        "dims": 2,
        "normalization": "none",
        "invariance": {"mirror": True, "rotation": True, "scale": True},  # the service default
    }
    assert meta["strategy"] == "icarl" and meta["strategy_params"]["nem_temperature"] == 0.05
    model = onnx.load_from_string(out.read_bytes())
    assert [i.name for i in model.graph.input] == ["landmarks"]
    dims = [d.dim_param or d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
    assert dims == ["N", 21, 3]
    assert [o.name for o in model.graph.output] == ["scores", "labels", "knownness", "unknown"]
    assert _export(data_dir, "nope", tmp_path / "x.onnx") == 2
    assert not (tmp_path / "x.onnx").exists()


@requires_landmarks
@pytest.mark.slow
def test_edge_target_uses_opset_13_and_gives_the_same_scores(served, tmp_path):
    _, data_dir = served
    out = tmp_path / "il2m-edge.onnx"
    assert _export(data_dir, "m-il2m", out, "--target", "edge") == 0
    model = onnx.load(str(out))
    assert [o.version for o in model.opset_import] == [13] and model.ir_version == 7
    with contextlib.closing(ModelRegistry.open(data_dir)) as registry:
        default, _ = export_version(registry, "m-il2m")
    hands = real_hands()[0][:300]
    assert np.abs(OnnxScorer(out).scores(hands) - OnnxScorer(default).scores(hands)).max() <= 1e-6


@pytest.mark.parametrize(
    ("features", "dims", "normalization"),
    [("Raw+WristEuclidean", 3, "scale"), ("WristDiff+AllEuclidean", 2, "scale"), ("AllDiff", 3, "none")],
)
def test_every_feature_part_dims_and_normalisation_export_exactly(features, dims, normalization):
    learner = IncrementalLearner(
        strategy="finetune",
        strategy_params={"epochs_first": 3},
        features=features,
        feature_dims=dims,
        feature_normalization=normalization,
        net=NetConfig(hidden=(32,)),
    )
    hands = synthetic(40)
    learner.learn({"x": hands[:20], "y": hands[20:] + 0.05})
    query = synthetic(200, seed=1)
    got = OnnxScorer(export_learner(learner)).scores(query)
    assert np.abs(got - learner.scores(query)).max() <= PARITY


def test_nem_without_exemplar_means_and_a_single_task_il2m_export_their_softmax():
    hands = synthetic(40)
    for strategy, params in (("icarl", {"nem": False}), ("il2m", {})):
        learner = IncrementalLearner(strategy=strategy, strategy_params={"epochs_first": 3, **params})
        learner.learn({"x": hands[:20], "y": hands[20:] + 0.05})
        got = OnnxScorer(export_learner(learner)).scores(synthetic(50, seed=2))
        assert np.abs(got - learner.scores(synthetic(50, seed=2))).max() <= PARITY


class Margin(Strategy):
    """A third-party rule with no export hook: scores are softmax of twice the logits."""

    name = "margin"

    @torch.no_grad()
    def scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(2 * net(x), dim=1)


def test_a_strategy_with_its_own_rule_and_no_export_hook_is_refused_by_name():
    learner = IncrementalLearner(strategy="finetune", strategy_params={"epochs_first": 2})
    hands = synthetic(20)
    learner.learn({"x": hands[:10], "y": hands[10:] + 0.05})
    learner.strategy = Margin()
    with pytest.raises(
        ExportNotSupportedError, match=r"'margin' .*Margin\) has its own scoring rule.*export_scores"
    ):
        export_learner(learner)


def test_an_untrained_model_or_an_unknown_target_is_refused():
    with pytest.raises(FailedPreconditionError, match="not learned any class"):
        export_learner(IncrementalLearner())
    learner = IncrementalLearner(strategy="finetune", strategy_params={"epochs_first": 2})
    hands = synthetic(20)
    learner.learn({"x": hands[:10], "y": hands[10:] + 0.05})
    with pytest.raises(InvalidInputError, match="unknown export target 'tflite'; known: onnxruntime, edge"):
        export_learner(learner, target="tflite")


@requires_landmarks
@pytest.mark.slow
def test_export_version_rpc_returns_the_clis_bytes_and_refuses_bad_requests(served, tmp_path):
    import grpc

    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

    client, data_dir = served
    reply = client.stub.ExportVersion(pb.ExportVersionRequest(model_id="m-il2m"), timeout=60)
    out = tmp_path / "cli.onnx"
    assert _export(data_dir, "m-il2m", out) == 0
    assert reply.model == out.read_bytes()
    assert reply.sha256 == "sha256:" + hashlib.sha256(reply.model).hexdigest()
    assert (reply.model_id, reply.version, reply.format, reply.target) == ("m-il2m", 2, "onnx", "onnxruntime")
    assert list(reply.class_names) == FIRST + SECOND
    assert reply.content_hash == read_metadata(reply.model)["content_hash"]
    old = client.stub.ExportVersion(pb.ExportVersionRequest(model_id="m-il2m", version=1, target="edge"))
    assert old.version == 1 and list(old.class_names) == FIRST and old.target == "edge"
    for request, code, text in (
        (
            pb.ExportVersionRequest(model_id="m-il2m", target="tflite"),
            "INVALID_ARGUMENT",
            "unknown export target",
        ),
        (
            pb.ExportVersionRequest(model_id="m-il2m", format="pt"),
            "INVALID_ARGUMENT",
            "unknown export format",
        ),
        (pb.ExportVersionRequest(model_id="nope"), "NOT_FOUND", "nope"),
        (pb.ExportVersionRequest(model_id="m-il2m", version=9), "NOT_FOUND", "has no version 9"),
    ):
        with pytest.raises(grpc.RpcError) as info:
            client.stub.ExportVersion(request, timeout=60)
        assert info.value.code().name == code and text in info.value.details(), info.value.details()


def test_an_extras_hook_adds_an_output_beside_the_scores_and_its_metadata():
    """The extension point for a known-ness score: computed from the shared penultimate features."""
    learner = IncrementalLearner(strategy="icarl", strategy_params={"epochs_first": 3})
    hands = synthetic(40)
    learner.learn({"x": hands[:20], "y": hands[20:] + 0.05})

    def max_logit(graph, learner):
        return {"max_logit": graph.op("ReduceMax", graph.logits(), axes=[1], keepdims=0)}, {
            "threshold": "1.5"
        }

    blob = export_learner(learner, extras=[max_logit])
    query = synthetic(30, seed=3)
    out = OnnxScorer(blob).run(query)
    with torch.no_grad():
        expected = learner.net(torch.from_numpy(learner.extractor(query))).max(dim=1).values.numpy()
    assert np.abs(out["max_logit"] - expected).max() <= PARITY
    assert np.abs(out["scores"] - learner.scores(query)).max() <= PARITY
    meta = read_metadata(blob)
    assert meta["threshold"] == "1.5"
    assert meta["outputs"] == ["scores", "labels", "knownness", "unknown", "max_logit"]


def test_a_one_class_model_exports_as_a_detector():
    learner = IncrementalLearner(strategy="icarl")
    hands = synthetic(30)
    learner.learn({"only": hands})
    assert learner.is_one_class
    query = np.concatenate([synthetic(20, seed=4), synthetic(20, seed=5) * 0.5])
    out = OnnxScorer(export_learner(learner)).run(query)
    assert out["scores"].shape == (40, 1) and np.all(out["scores"] == 1.0) and np.all(out["labels"] == 0)
    assert np.abs(out["knownness"] - learner.knownness(query)).max() <= PARITY
    assert read_metadata(export_learner(learner))["knownness_kind"] == "cosine-input"


@requires_landmarks
@pytest.mark.parametrize("scores", ["softmax", "logits"])
def test_il2m_exports_its_rectification_in_either_score_space(scores):
    """FACIL's logit-space IL2M scales logits then takes a softmax: the graph must do the same."""
    learner = IncrementalLearner(
        strategy="il2m", strategy_params={"epochs_first": 10, "epochs_incremental": 5, "scores": scores}
    )
    learner.learn(task(FIRST[:4]))
    learner.learn(task(["e"]))
    hands = real_hands()[0][:600]
    assert learner.strategy.num_old == 4
    got = OnnxScorer(export_learner(learner)).scores(hands)
    assert np.abs(got - learner.scores(hands)).max() <= PARITY


@requires_landmarks
@pytest.mark.parametrize(
    ("invariance", "space"),
    [("all", "features"), ("mirror", "features"), ("all", "hand-v1"), ("rotation+scale", "hand-v1")],
)
def test_canonical_pose_prior_knownness_and_temperature_export_exactly(invariance, space):
    """The user's-regime defaults: canonical landmarks, the prior space's known-ness (the paper
    features' or hand-v1's; with a partial invariance the model's features are not the space's),
    tempered scores, and an ``unknown`` output that is the server's answer."""
    names = ["a", "b", "l", "y"]
    lm, labels, classes, subjects = real_hands()
    learner = IncrementalLearner(
        strategy="icarl",
        strategy_params={"epochs_first": 5},
        feature_invariance=invariance,
        open_set_score="prior",
        open_set_space=space,
    )
    learner.learn({n: lm[(labels == classes.index(n)) & (subjects == 1)][:5] for n in names})
    held = {n: lm[(labels == classes.index(n)) & (subjects == 2)][:5] for n in names}
    cal = learner.calibrate_open_set(held)
    assert learner.temperature > 1.0 and cal.kind == "prior-cosine" and cal.space == space
    assert f"prior-cosine in {space}" in cal.describe()
    query = lm[subjects >= 3][:300].copy()
    query[::2, :, 0] = 1.0 - query[::2, :, 0]  # half of them mirrored
    out = OnnxScorer(export_learner(learner)).run(query)
    pred = learner.predict(query, open_set=True)
    assert np.abs(out["scores"] - pred.scores).max() <= PARITY
    assert np.abs(out["knownness"] - pred.knownness).max() <= PARITY
    near = np.abs(pred.knownness - cal.threshold) < 1e-5  # float rounding may fall either side
    assert (out["unknown"][~near] == pred.unknown[~near]).all() and pred.unknown.any()
    assert read_metadata(export_learner(learner))["knownness_kind"] == "prior-cosine"
