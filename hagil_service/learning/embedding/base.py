"""A pretrained hand-shape embedding: canonical landmarks -> the paper's features -> an MLP body.

The body has HagilNet's shape (Linear, BatchNorm, ReLU, Dropout per layer), so one set of weights
serves two ways: frozen, as the feature extractor every strategy trains on top of, or as the
initial body of a HagilNet that is then fine-tuned (``LearnerConfig.embedding_mode``). Serving runs
the eval-mode body with batch norm folded, in NumPy; fine-tuning gets a torch module.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.features import FeatureExtractor, FeatureSpec
from hagil_service.learning.nn import HagilNet, NetConfig

BODY_PREFIX = "body."
META_KEY = "meta"
CENTRE_KEY = "centre"


def arrays_digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over names, dtypes, shapes and bytes, in name order (independent of the file's zip bytes)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


@dataclass
class Embedding:
    """A loaded embedding: ``embed(landmarks) -> N x dims``; ``features_to_embedding`` for features."""

    name: str
    spec: FeatureSpec
    net_config: NetConfig
    body_state: dict[str, np.ndarray]
    centre: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.extractor = FeatureExtractor(self.spec)
        net = self.torch_net()
        self.in_features = net.in_features
        self.dims = net.feature_dim
        self._layers = [(w.astype(np.float32), b.astype(np.float32)) for w, b in net.numpy_layers()[0]]
        arrays = {BODY_PREFIX + k: v for k, v in self.body_state.items()} | {CENTRE_KEY: self.centre}
        self.weights_hash = arrays_digest(arrays)

    @property
    def identity(self) -> dict[str, str]:
        """What a version records: the name and the hash of the weights."""
        return {"name": self.name, "weights_sha256": self.weights_hash}

    def torch_net(self) -> HagilNet:
        """A fresh HagilNet (no head) whose body holds these weights, in eval mode."""
        net = HagilNet(self.spec.size, 0, self.net_config)
        net.body.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in self.body_state.items()})
        net.eval()
        return net

    def load_into(self, net: HagilNet) -> None:
        """Copy the body into ``net`` (HagilNet's initialisation); its shape must be this body's."""
        try:
            net.body.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in self.body_state.items()})
        except RuntimeError as exc:
            raise InvalidInputError(
                f"embedding {self.name!r} has body {list(self.net_config.hidden)} "
                f"(batch_norm={self.net_config.batch_norm}); the net config must match to start from it: "
                f"{exc}"
            ) from None

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Folded eval-mode layers (W^T, b), each followed by ReLU (what the ONNX export writes)."""
        return [(w.copy(), b.copy()) for w, b in self._layers]

    def features_to_embedding(self, feats: np.ndarray) -> np.ndarray:
        x = np.asarray(feats, np.float32)
        for w, b in self._layers:
            x = np.maximum(x @ w + b, 0.0)
        return x

    def embed(self, landmarks: np.ndarray) -> np.ndarray:
        """N x dims embeddings of N hands (or one hand, 21 x D)."""
        return self.features_to_embedding(self.extractor(landmarks))

    __call__ = embed

    # ----- file format ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        meta = dict(self.meta)
        meta.update(
            name=self.name,
            feature_spec=self.spec.to_dict(),
            net=self.net_config.model_dump(mode="json"),
            weights_sha256=self.weights_hash,
        )
        arrays = {BODY_PREFIX + k: v for k, v in self.body_state.items()}
        arrays[CENTRE_KEY] = self.centre
        arrays[META_KEY] = np.array(json.dumps(meta, sort_keys=True))
        with Path(path).open("wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | Path, name: str | None = None) -> Embedding:
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(str(arrays.pop(META_KEY)))
            centre = arrays.pop(CENTRE_KEY).astype(np.float32)
        except (OSError, ValueError, KeyError) as exc:
            raise InvalidInputError(f"{path}: not an embedding weights file ({exc})") from None
        body = {k[len(BODY_PREFIX) :]: v for k, v in arrays.items() if k.startswith(BODY_PREFIX)}
        emb = cls(
            name=name or str(meta["name"]),
            spec=FeatureSpec.from_dict(meta["feature_spec"]),
            net_config=NetConfig.model_validate(meta["net"]),
            body_state=body,
            centre=centre,
            meta=meta,
        )
        recorded = meta.get("weights_sha256")
        if recorded and recorded != emb.weights_hash:
            raise InvalidInputError(
                f"{path}: weights hash {emb.weights_hash[:12]} != recorded {recorded[:12]}"
            )
        return emb


class EmbeddedFeatures:
    """The learner's extractor when an embedding is frozen: landmarks -> features -> embedding."""

    def __init__(self, embedding: Embedding) -> None:
        self.embedding = embedding
        self.spec = embedding.spec
        self.size = embedding.dims

    def __call__(self, landmarks: np.ndarray) -> np.ndarray:
        return self.embedding.embed(landmarks)

    def of_valid(self, lm: np.ndarray) -> np.ndarray:
        """Embeddings of landmarks already through ``validate_landmarks`` (no second check)."""
        return self.embedding.features_to_embedding(self.embedding.extractor.of_valid(lm))
