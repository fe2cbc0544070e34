"""Pretrains a hand-shape embedding: ``python -m hagil_service.learning.embedding.train --out hand-v1.npz``.

Deterministic from ``--seed`` (one torch thread, deterministic algorithms, NumPy generators seeded
from it): the same code, data and torch build give the same weights, bit for bit. The weights file
records the data's fingerprint and the sha256 of the code that made it (``code_sha256``), so a test
can tell whether the shipped file still matches what this script would produce.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from hagil_service.learning.embedding.augment import Augment, augment
from hagil_service.learning.embedding.base import Embedding
from hagil_service.learning.embedding.corpus import DATASETS, DEFAULT_ROOT, Corpus, load_corpus
from hagil_service.learning.embedding.losses import CosineHead, Projection, supcon_loss
from hagil_service.learning.features import FeatureExtractor, FeatureSpec
from hagil_service.learning.nn import HagilNet, NetConfig

PACKAGE = Path(__file__).resolve().parents[1]
CODE_FILES = (
    "embedding/train.py",
    "embedding/corpus.py",
    "embedding/augment.py",
    "embedding/losses.py",
    "features/spec.py",
    "features/canonical.py",
    "nn/hagilnet.py",
)
"""The sources whose change can change the weights (the file format and serving code are not here)."""


@dataclass(frozen=True)
class TrainConfig:
    loss: Literal["supcon", "cosine"] = "cosine"
    epochs: int = 40
    samples_per_epoch: int = 8192
    batch: int = 512
    lr: float = 2e-3
    weight_decay: float = 1e-4
    temperature: float = 0.1  # supcon
    scale: float = 16.0  # cosine head
    projection: int = 64
    hidden: tuple[int, ...] = (256, 128)
    dropout: float = 0.1
    seed: int = 0
    datasets: tuple[str, ...] = DATASETS
    exclude_classes: tuple[str, ...] = ()
    augment: Augment = field(default_factory=Augment)


def code_sha256() -> str:
    h = hashlib.sha256()
    for rel in CODE_FILES:
        h.update(rel.encode() + b"\0" + (PACKAGE / rel).read_bytes())
    return h.hexdigest()


def build_platform() -> str:
    """What bit-for-bit reproduction depends on beyond code and data: machine and SIMD kernels."""
    from threadpoolctl import threadpool_info

    blas = sorted(
        f"{i.get('internal_api')}-{i.get('architecture')}"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    )
    return f"{platform.machine()} torch-cpu-{torch.backends.cpu.get_cpu_capability()} numpy-{'/'.join(blas)}"


def _weights(corpus: Corpus) -> np.ndarray:
    """Sampling weights: every label equally often, split equally among the data sets that have it."""
    w = np.zeros(len(corpus), np.float64)
    for lab in np.unique(corpus.labels):
        rows = corpus.labels == lab
        srcs = np.unique(corpus.source[rows])
        for s in srcs:
            m = rows & (corpus.source == s)
            w[m] = 1.0 / (m.sum() * len(srcs))
    return w / w.sum()


def train(cfg: TrainConfig, root: Path = DEFAULT_ROOT, name: str = "hand-v1", log: bool = False) -> Embedding:
    start = time.perf_counter()
    torch.use_deterministic_algorithms(True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            return _train(cfg, root, name, log, start)
    finally:
        torch.set_num_threads(threads)


def _train(cfg: TrainConfig, root: Path, name: str, log: bool, start: float) -> Embedding:
    cpu_start = time.process_time()
    corpus = load_corpus(root, cfg.datasets, cfg.exclude_classes)
    spec = FeatureSpec.parse(invariance="all")
    ext = FeatureExtractor(spec)
    net_cfg = NetConfig(hidden=cfg.hidden, dropout=cfg.dropout, batch_norm=True)
    net = HagilNet(spec.size, 0, net_cfg)
    classes = len(corpus.label_names)
    head: torch.nn.Module = (
        Projection(net.feature_dim, cfg.projection)
        if cfg.loss == "supcon"
        else CosineHead(net.feature_dim, classes, cfg.scale)
    )
    params = list(net.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * (cfg.samples_per_epoch // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=steps, pct_start=0.1)
    rng = np.random.default_rng(cfg.seed)
    p = _weights(corpus)
    losses = []
    net.train()
    for epoch in range(cfg.epochs):
        idx = rng.choice(len(corpus), cfg.samples_per_epoch, p=p)
        y_all = torch.from_numpy(corpus.labels[idx])
        views = [torch.from_numpy(ext(augment(corpus.landmarks[idx], rng, cfg.augment))) for _ in range(2)]
        total = 0.0
        for s in range(0, cfg.samples_per_epoch - cfg.batch + 1, cfg.batch):
            y = y_all[s : s + cfg.batch]
            if cfg.loss == "supcon":
                x = torch.cat([v[s : s + cfg.batch] for v in views])
                loss = supcon_loss(head(net.features(x)), torch.cat([y, y]), cfg.temperature)
            else:
                x = views[epoch % 2][s : s + cfg.batch]
                loss = F.cross_entropy(head(net.features(x)), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        losses.append(total / (cfg.samples_per_epoch // cfg.batch))
        if log:
            print(
                f"epoch {epoch + 1}/{cfg.epochs} loss {losses[-1]:.4f} ({time.perf_counter() - start:.0f} s)"
            )
    net.eval()
    body = {k: v.detach().numpy().copy() for k, v in net.body.state_dict().items()}
    with torch.no_grad():
        z = net.features(torch.from_numpy(ext(corpus.landmarks))).numpy()
    centre = (z * p[:, None]).sum(axis=0).astype(np.float32)  # SimpleShot's base mean, balanced
    meta = {
        "train_config": json.loads(json.dumps(asdict(cfg))),
        "data_fingerprint": corpus.fingerprint,
        "code_sha256": code_sha256(),
        "torch_version": torch.__version__,
        "numpy_version": np.__version__,
        "platform": build_platform(),
        "labels": corpus.label_names,
        "samples": len(corpus),
        "final_loss": losses[-1] if losses else None,
        "train_seconds": round(time.perf_counter() - start, 1),
        "train_cpu_seconds": round(time.process_time() - cpu_start, 1),
    }
    return Embedding(name, spec, net_cfg, body, centre, meta)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    exclude = tuple(c for c in (args.exclude or "").split(",") if c)
    return TrainConfig(
        loss=args.loss,
        epochs=args.epochs,
        seed=args.seed,
        exclude_classes=exclude,
        datasets=tuple(args.datasets.split(",")),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="folder of the data sets")
    p.add_argument("--loss", choices=("supcon", "cosine"), default=TrainConfig.loss)
    p.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--datasets", default=",".join(DATASETS))
    p.add_argument("--exclude", default="", help="comma-separated Massey classes whose shapes to leave out")
    p.add_argument("--name", default="hand-v1")
    args = p.parse_args(argv)
    emb = train(config_from_args(args), args.root, args.name, log=True)
    emb.save(args.out)
    print(
        f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB) in {emb.meta['train_seconds']} s, "
        f"weights sha256 {emb.weights_hash[:16]}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
