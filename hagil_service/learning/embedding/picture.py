"""A picture of an embedding on classes it never saw: ``python -m hagil_service.learning.embedding.picture``.

Takes leave-classes-out fold 0 (``evaluate``'s), pretrained without the fold's 12 Massey shapes, and
plots those 12 classes' hands (all five people) in the first two principal components of the
SimpleShot-normalised embedding, beside the same for the 670 raw features. PCA, not t-SNE: scikit-learn
is not a dependency; PCA is linear, so a cluster apart here is apart in the embedding too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hagil_service.learning.data import load_dataset
from hagil_service.learning.embedding.corpus import DEFAULT_ROOT
from hagil_service.learning.embedding.evaluate import pretrained, splits
from hagil_service.learning.embedding.train import TrainConfig
from hagil_service.learning.features import FeatureExtractor, FeatureSpec


def _pca2(x: np.ndarray) -> np.ndarray:
    c = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    return c @ vt[:2].T


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/embedding_heldout_pca.png"))
    p.add_argument("--loss", choices=("supcon", "cosine"), default=TrainConfig.loss)
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    p.add_argument("--cache", type=Path, default=Path("/tmp/hagil-embedding-cache"))
    args = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    split = splits("lco", args.root, 0)[0]
    cfg = TrainConfig(loss=args.loss, datasets=tuple(split["datasets"]), exclude_classes=split["exclude"])
    emb = pretrained(cfg, args.root, args.cache, f"lco-fold0-{args.loss}")
    d = load_dataset(args.root / "massey_asl_mediapipe")
    rows = np.isin(d.labels, split["classes"])
    lm, y = d.landmarks[rows], d.labels[rows]
    views = {
        f"hand-v1 recipe ({args.loss}), pretrained without these classes": _unit(emb.embed(lm) - emb.centre),
        "670 paper features (no embedding)": _unit(FeatureExtractor(FeatureSpec())(lm)),
    }
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    cmap = plt.get_cmap("tab20")
    for ax, (title, z) in zip(axes, views.items(), strict=True):
        xy = _pca2(z)
        for i, c in enumerate(split["classes"]):
            m = y == c
            ax.scatter(xy[m, 0], xy[m, 1], s=6, color=cmap(i % 20), alpha=0.6)
            cx, cy = np.median(xy[m], axis=0)
            ax.text(cx, cy, d.class_names[c], fontsize=13, weight="bold", ha="center", va="center")
        ax.set_title(title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        f"Massey, {len(split['classes'])} held-out classes, 5 people: first two principal components"
    )
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
