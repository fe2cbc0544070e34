"""Open-set search 3: training changes - outlier exposure on synthetic hands (finger chains swapped between
hands of different classes; Hendrycks et al. 2019), rotation/scale augmentation, a batch centre loss
(Wen et al. 2016).

Run from the repository root:
    [RUNS=10] [CENTER=w] [DS=npz] .venv/bin/python scripts/openset_search/training_variants.py \
        LAMBDA RATIO [AUG [MIN_MOVE]]
"""

import collections
import sys

import numpy as np
import torch
import torch.nn.functional as F
from search_common import figures, load_split, spread_below_median, teach_half

from hagil_service.learning.openset import fit_score, knownness
from hagil_service.learning.strategies.base import mlp_np
from hagil_strategies.icarl import ICaRL

torch.set_num_threads(1)
FINGERS = [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16], [17, 18, 19, 20]]
PALM = [0, 1, 5, 9, 13, 17]


def align(src, dst):
    """rigid+scale transform mapping src palm to dst palm (Umeyama); returns transformed src."""
    a = src[PALM]
    b = dst[PALM]
    ma = a.mean(0)
    mb = b.mean(0)
    A = a - ma
    Bm = b - mb
    U, S, Vt = np.linalg.svd(A.T @ Bm)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1] * (A.shape[1] - 1) + [d])
    R = U @ D @ Vt
    s = (S * np.diag(D)).sum() / (A**2).sum()
    return (src - ma) @ R * s + mb


def synth(lm, labels, n, rng, min_move=0.25):
    out = []
    tries = 0
    scale = np.linalg.norm(lm[:, 9] - lm[:, 0], axis=1)
    while len(out) < n and tries < n * 20:
        tries += 1
        i, j = rng.integers(len(lm), size=2)
        if labels[i] == labels[j]:
            continue
        a = lm[i]
        b = align(lm[j], a)
        k = rng.integers(1, 3)  # swap 1 or 2 fingers
        fs = rng.choice(5, size=k, replace=False)
        new = a.copy()
        moved = 0
        for f in fs:
            ch = FINGERS[f]
            new[ch] = b[ch] - b[ch[0]] + a[ch[0]]
            moved = max(moved, np.linalg.norm(new[ch] - a[ch], axis=1).max() / scale[i])
        if moved < min_move:
            continue
        out.append(new)
    return np.array(out, dtype=np.float32)


def augment(lm, rng, rot=15, sc=0.1):
    n = len(lm)
    th = np.deg2rad(rng.uniform(-rot, rot, n))
    s = rng.uniform(1 - sc, 1 + sc, n)
    c, si = np.cos(th), np.sin(th)
    out = lm.copy()
    w = lm[:, :1, :2]
    xy = lm[:, :, :2] - w
    out[:, :, 0] = w[:, :, 0] + s[:, None] * (c[:, None] * xy[:, :, 0] - si[:, None] * xy[:, :, 1])
    out[:, :, 1] = w[:, :, 1] + s[:, None] * (si[:, None] * xy[:, :, 0] + c[:, None] * xy[:, :, 1])
    return out


class OE(ICaRL):
    lam = 0.5
    ext = None
    ratio = 1.0
    aug = 0
    minmove = 0.25
    center = float(__import__("os").environ.get("CENTER", "0"))

    def training_set(self, ctx):
        x, y = super().training_set(ctx)
        if self.aug <= 0:
            return x, y
        xs = [x]
        ys = [y]
        for _ in range(self.aug):
            xs.append(torch.from_numpy(self.ext(augment(ctx.landmarks, ctx.rng))))
            ys.append(ctx.y)
        return torch.cat(xs), torch.cat(ys)

    def prepare_training(self, ctx, x, y):
        super().prepare_training(ctx, x, y)
        mx_l = [ctx.memory.landmarks[c] for c in ctx.memory.classes]
        lm = np.concatenate([ctx.landmarks] + mx_l) if mx_l else ctx.landmarks
        lab = np.concatenate(
            [ctx.y.numpy()] + [np.full(len(ctx.memory.landmarks[c]), c) for c in ctx.memory.classes]
        )
        out = (
            synth(lm[:, :, : ctx.landmarks.shape[2]], lab, int(len(x) * self.ratio), ctx.rng, self.minmove)
            if self.lam > 0
            else []
        )
        self._ox = torch.from_numpy(self.ext(out)) if len(out) else None

    def loss(self, ctx, idx, xb, yb, logits):
        loss = super().loss(ctx, idx, xb, yb, logits)
        if self.center > 0 and ctx.net.training:
            f = F.normalize(ctx.net.features(xb), dim=1)
            cls = yb.unique()
            cl = 0
            for c in cls:
                fc = f[yb == c]
                cl = cl + ((fc - fc.mean(0)) ** 2).sum()
            loss = loss + self.center * cl / len(yb)
        if getattr(self, "_ox", None) is None or not ctx.net.training:
            return loss
        j = torch.randint(len(self._ox), (len(idx),), generator=ctx.generator)
        zo = ctx.net(self._ox[j])
        return loss + self.lam * (-F.log_softmax(zo, 1).mean(1)).mean()


def main(lam, ratio, runs=5, ds=None, aug=0, minmove=0.25):
    data, split = load_split(ds)
    cn = data.class_names
    R = collections.defaultdict(list)

    def prepare(L):
        if lam > 0 or aug > 0 or __import__("os").environ.get("CENTER"):
            s = OE(L.strategy.params)
            s.lam = lam
            s.ext = L.extractor
            s.ratio = ratio
            s.aug = aug
            s.minmove = minmove
            L.strategy = s

    for run in range(runs):
        L, known, held, isk = teach_half(split, cn, run, prepare)
        test = split.test
        body, head = L.net.numpy_layers()
        mx, my = L.memory.arrays()
        xt = L.extractor(test.landmarks)
        f = mlp_np(xt, body)
        z = f @ head[0] + head[1]
        hx = L.extractor(np.concatenate([held[c] for c in known]))
        hf = mlp_np(hx, body)
        hz = hf @ head[0] + head[1]
        fe = mlp_np(mx, body)
        p = L.predict(test.landmarks)
        truth = np.array([cn[c] for c in test.labels[isk]])
        R["acc"].append((np.array(p.names)[isk] == truth).mean() * 100)
        for kind in ("mahalanobis", "msp", "energy", "cosine", "knn"):
            st = fit_score(kind, fe, my, **({"k": 3} if kind == "knn" else {}))
            s = knownness(kind, st, f, z)
            h = knownness(kind, st, hf, hz)
            R[kind].append(figures(s, isk, (spread_below_median(h, 1.5), spread_below_median(h, 2))))
    print(f"lam={lam} ratio={ratio} aug={aug} mm={minmove} acc={np.mean(R['acc']):.2f}")
    for k in ("mahalanobis", "msp", "energy", "cosine", "knn"):
        a = np.array(R[k]).mean(0)
        print(
            f"  {k:12s} auroc {a[0]:.3f} fpr {a[1]:.3f} | s1.5 acc {a[2]:.3f} rej {a[3]:.3f}"
            f" | s2 acc {a[4]:.3f} rej {a[5]:.3f}",
            flush=True,
        )


if __name__ == "__main__":
    import os

    ds = os.environ.get("DS")
    main(
        float(sys.argv[1]),
        float(sys.argv[2]),
        runs=int(os.environ.get("RUNS", "5")),
        ds=ds,
        aug=int(sys.argv[3]) if len(sys.argv) > 3 else 0,
        minmove=float(sys.argv[4]) if len(sys.argv) > 4 else 0.25,
    )
