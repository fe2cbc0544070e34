"""The shipped hand-shape embedding: loading, config choice, versions that record it, ONNX parity,
and a training script whose output the shipped weights are."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import numpy as np
import pytest
import torch
from service_helpers import LANDMARKS, SHARED, requires_landmarks

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError, NotFoundError
from hagil_service.config import ModelSettings
from hagil_service.learning.embedding import Embedding, available_embeddings, load_embedding, registry
from hagil_service.learning.embedding.corpus import DATASETS, dataset_fingerprint, load_corpus, shapes_of
from hagil_service.learning.embedding.shipped import HAND_V1
from hagil_service.learning.embedding.train import TrainConfig, code_sha256, train
from hagil_service.learning.export.onnx_export import export_learner, read_metadata
from hagil_service.learning.export.runtime import OnnxScorer
from hagil_service.learning.features import FeatureSpec
from hagil_service.learning.features.canonical import mirror_image, rotate_about_wrist
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.nn import HagilNet, NetConfig

requires_corpus = pytest.mark.skipif(
    not all((SHARED / d / "landmarks.npz").is_file() for d in DATASETS), reason="needs ../shared/datasets"
)
FAST = {"epochs_first": 8, "epochs_incremental": 4}


def massey(classes: str = "0123abcd", per_class: int = 12) -> dict[str, np.ndarray]:
    with np.load(LANDMARKS, allow_pickle=False) as z:
        lm, labels, names, subjects = (
            z["landmarks"],
            z["labels"],
            [str(c) for c in z["class_names"]],
            z["subjects"],
        )
    return {c: lm[(labels == names.index(c)) & (subjects == 1)][:per_class] for c in classes}


def tiny_embedding(name: str, seed: int) -> Embedding:
    """An untrained embedding of another shape (a stand-in for a second set of weights)."""
    torch.manual_seed(seed)
    spec = FeatureSpec.parse(invariance="all")
    cfg = NetConfig(hidden=(32, 16), dropout=0.0)
    body = {k: v.numpy().copy() for k, v in HagilNet(spec.size, 0, cfg).body.state_dict().items()}
    return Embedding(name, spec, cfg, body, np.zeros(16, np.float32), {})


def test_the_shipped_embedding_is_listed_loads_and_is_small():
    assert "hand-v1" in available_embeddings()
    emb = load_embedding("hand-v1")
    assert HAND_V1.stat().st_size <= 2_000_000
    assert emb.dims == 128 and emb.spec.invariance.name == "mirror+rotation+scale"
    assert emb.meta["weights_sha256"] == emb.weights_hash  # Embedding.load checks it too
    hands = np.random.default_rng(0).uniform(0.2, 0.8, (4, 21, 3)).astype(np.float32)
    z = emb.embed(hands)
    assert z.shape == (4, 128) and np.isfinite(z).all() and (z >= 0).all()
    assert np.allclose(emb.embed(mirror_image(hands)), z, atol=1e-4)  # canonical pose first
    with pytest.raises(NotFoundError, match="unknown embedding 'nope'.*hand-v1"):
        load_embedding("nope")


def test_an_embedding_plugin_is_found_by_its_entry_point(monkeypatch):
    ep = EntryPoint("plug-emb", "tests_embedding_plugin:make", registry.EMBEDDING_GROUP)
    monkeypatch.setattr(registry, "group_entry_points", lambda group: (ep,) if group == ep.group else ())
    import sys
    import types

    mod = types.ModuleType("tests_embedding_plugin")
    mod.make = lambda: tiny_embedding("plug-emb", 1)  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "tests_embedding_plugin", mod)
    monkeypatch.setattr(registry, "_cache", {})
    assert "plug-emb" in available_embeddings() and "hand-v1" in available_embeddings()
    assert load_embedding("plug-emb").dims == 16


@requires_landmarks
def test_config_chooses_frozen_or_init_per_model():
    frozen = IncrementalLearner(LearnerConfig(embedding="hand-v1", strategy_params=FAST))
    emb = load_embedding("hand-v1")
    assert frozen.net.in_features == emb.dims and frozen.feature_spec == emb.spec
    init = IncrementalLearner(LearnerConfig(embedding="hand-v1", embedding_mode="init", strategy_params=FAST))
    assert init.net.in_features == emb.spec.size
    for k, v in init.net.body.state_dict().items():  # the body starts from the embedding
        assert np.array_equal(v.numpy(), emb.body_state[k]), k
    plain = IncrementalLearner(LearnerConfig())
    assert plain.embedding is None and plain.net.in_features == 670 and not plain.feature_spec.invariance.any
    # ModelSettings carries the choice into the learner config (server-wide or per model).
    fields = ModelSettings(embedding="hand-v1", embedding_mode="init").learner_fields()
    assert LearnerConfig.model_validate(fields).embedding_mode == "init"
    with pytest.raises(InvalidInputError, match="leave features"):
        IncrementalLearner(LearnerConfig(embedding="hand-v1", features="WristDiff"))
    with pytest.raises(InvalidInputError, match="net.hidden"):
        IncrementalLearner(
            LearnerConfig(embedding="hand-v1", embedding_mode="init", net=NetConfig(hidden=(64,)))
        )
    with pytest.raises(NotFoundError):
        IncrementalLearner(LearnerConfig(embedding="no-such-embedding"))
    for learner in (frozen, init):
        learner.learn(massey())
        assert (learner.predict(np.concatenate(list(massey().values()))).labels >= 0).all()


@requires_landmarks
def test_a_version_records_its_embedding_and_never_loads_with_another(monkeypatch):
    monkeypatch.setattr(registry, "_cache", {})
    registry.register_embedding(tiny_embedding("swap-emb", 1))
    learner = IncrementalLearner(LearnerConfig(embedding="swap-emb", strategy_params=FAST))
    learner.learn(massey("abc"))
    blob = learner.to_bytes()
    state = torch.load(__import__("io").BytesIO(blob), weights_only=True)
    assert state["embedding"] == {
        "name": "swap-emb",
        "weights_sha256": load_embedding("swap-emb").weights_hash,
    }
    again = IncrementalLearner.from_bytes(blob)
    hands = massey("abc")["a"]
    assert np.array_equal(again.scores(hands), learner.scores(hands))
    registry.register_embedding(tiny_embedding("swap-emb", 2))  # other weights under the same name
    with pytest.raises(FailedPreconditionError, match="trained on embedding 'swap-emb'"):
        IncrementalLearner.from_bytes(blob)
    plain = IncrementalLearner(LearnerConfig(strategy_params=FAST))
    plain.learn(massey("ab"))
    assert IncrementalLearner.from_bytes(plain.to_bytes()).embedding is None


@requires_landmarks
@pytest.mark.parametrize("mode", ["frozen", "init"])
def test_onnx_export_includes_the_embedding_and_canonical_pose(mode):
    learner = IncrementalLearner(
        LearnerConfig(embedding="hand-v1", embedding_mode=mode, strategy_params=FAST)
    )
    learner.learn(massey())
    blob = export_learner(learner)
    meta = read_metadata(blob)
    assert meta["embedding"] == {**load_embedding("hand-v1").identity, "mode": mode}
    with np.load(LANDMARKS, allow_pickle=False) as z:
        hands = z["landmarks"][::5]
    rotated = rotate_about_wrist(hands, np.random.default_rng(0).uniform(-45, 45, len(hands)))
    scorer = OnnxScorer(blob)
    for batch in (hands, mirror_image(hands), rotated):
        out = scorer.run(batch)
        # float32 through the embedding's layers and the head in another summation order: a few ulps
        # of the largest logits (1.1e-5 seen once on 502 hands)
        assert np.abs(out["scores"] - learner.scores(batch)).max() <= 3e-5
        known = learner.knownness(batch)
        assert np.abs(out["knownness"] - known).max() <= 1e-5 * max(1.0, float(np.abs(known).max()))


def test_onnx_export_canonicalises_a_model_with_feature_invariance():
    """Without an embedding too: a model with invariance on exported its features uncanonicalised."""
    rng = np.random.default_rng(0)
    base = rng.uniform(0.3, 0.7, (3, 1, 21, 3)).astype(np.float32)
    data = {f"c{i}": base[i] + rng.normal(0, 0.01, (20, 21, 3)).astype(np.float32) for i in range(3)}
    learner = IncrementalLearner(
        LearnerConfig(feature_invariance="all", feature_dims=3, strategy_params=FAST)
    )
    learner.learn(data)
    hands = mirror_image(np.concatenate(list(data.values())))
    out = OnnxScorer(export_learner(learner)).run(hands)
    assert np.abs(out["scores"] - learner.scores(hands)).max() <= 1e-5


@requires_corpus
def test_leave_classes_out_removes_the_shapes_from_every_data_set():
    held = shapes_of(["0", "d", "s"])
    assert held == {"0", "o", "d", "1", "s"}
    corpus = load_corpus(exclude_classes=["0", "d", "s"])
    assert not {"o", "d", "1", "s"} & set(corpus.label_names)
    assert "kazuhito00:Pointer" not in corpus.label_names and "kazuhito00:Close" not in corpus.label_names
    assert "kazuhito00:Open" in corpus.label_names and "a" in corpus.label_names


@requires_corpus
def test_training_is_deterministic_on_a_reduced_config():
    cfg = TrainConfig(epochs=1, samples_per_epoch=1024, batch=256)
    a, b = train(cfg), train(cfg)
    assert a.weights_hash == b.weights_hash
    assert all(np.array_equal(a.body_state[k], b.body_state[k]) for k in a.body_state)
    other = train(TrainConfig(epochs=1, samples_per_epoch=1024, batch=256, seed=1))
    assert other.weights_hash != a.weights_hash


@requires_corpus
def test_the_shipped_weights_record_todays_data_and_code():
    """The shipped file came from this code and these data (else re-run the script: docs/RESULTS.md)."""
    meta = load_embedding("hand-v1").meta
    assert meta["code_sha256"] == code_sha256(), (
        "training code changed: re-run python -m hagil_service.learning.embedding.train"
    )
    assert meta["data_fingerprint"] == {d: dataset_fingerprint(SHARED / d) for d in DATASETS}
    assert meta["train_config"]["seed"] == 0 and meta["train_config"]["exclude_classes"] == []


@requires_corpus
@pytest.mark.slow
def test_the_shipped_weights_are_what_the_script_produces():
    """Re-runs the real training (about a minute of one core): bit for bit on the torch build that
    made them (recorded); on another build, the same embedding within float rounding."""
    shipped = load_embedding("hand-v1")
    cfg = TrainConfig()
    assert shipped.meta["train_config"] == __import__("json").loads(
        __import__("json").dumps(__import__("dataclasses").asdict(cfg))
    )
    fresh = train(cfg)
    if shipped.meta["torch_version"] == torch.__version__ and shipped.meta["numpy_version"] == np.__version__:
        assert fresh.weights_hash == shipped.weights_hash
    else:  # documented tolerance: the embeddings of real hands agree to 1e-3 relative
        with np.load(LANDMARKS, allow_pickle=False) as z:
            hands = z["landmarks"][::10]
        a, b = fresh.embed(hands), shipped.embed(hands)
        assert np.abs(a - b).max() <= 1e-3 * max(1.0, float(np.abs(b).max()))
