"""Open-set search 2: Mahalanobis variants on HagilNet's layers (shrinkage, pre-activation, first layer,
relative Mahalanobis of Ren et al. 2021, layer ensembles of Lee et al. 2018), Massey 3,4, 5 runs.

Run from the repository root: .venv/bin/python scripts/openset_search/penultimate_variants.py [NPZ]
"""

import collections
import sys

import numpy as np
import torch
from search_common import figures, load_split, spread_below_median, teach_half, zs

torch.set_num_threads(1)
ds = sys.argv[1] if len(sys.argv) > 1 else None
data, split = load_split(ds)
cn = data.class_names


def layers(x, body, pre=False):
    outs = []
    for w, b in body:
        h = x @ w + b
        outs.append(h.copy())
        x = np.maximum(h, 0)
        outs[-1] = h if pre else x
    return outs


def gauss(feats, labels, sh):
    cls = np.unique(labels)
    mu = np.stack([feats[labels == c].mean(0) for c in cls])
    cen = feats - mu[np.searchsorted(cls, labels)]
    cov = cen.T @ cen / len(feats)
    d = cov.shape[0]
    cov = (1 - sh) * cov + sh * np.trace(cov) / d * np.eye(d)
    P = np.linalg.inv(cov)
    return mu, P


def md(x, mu, P):
    d = x[:, None, :] - mu[None]
    return np.einsum("ncf,fg,ncg->nc", d, P, d)


res = collections.defaultdict(list)


for run in range(5):
    L, known, held, isk = teach_half(split, cn, run)
    test = split.test
    body, head = L.net.numpy_layers()
    mx, my = L.memory.arrays()
    hx = L.extractor(np.concatenate([held[c] for c in known]))
    xt = L.extractor(test.landmarks)
    S = {}
    for pre in (False, True):
        Le = layers(mx, body, pre)
        Lt = layers(xt, body, pre)
        Lh = layers(hx, body, pre)
        for li in range(len(body)):
            for sh in (0.1, 0.3, 0.5, 0.7, 0.9):
                mu, P = gauss(Le[li], my, sh)
                k = f"L{li}{'pre' if pre else ''}_s{sh}"
                S[k] = (-md(Lt[li], mu, P).min(1), -md(Lh[li], mu, P).min(1))
                # relative mahalanobis: global gaussian
                mu0, P0 = gauss(Le[li], np.zeros(len(my), int), sh)
                S[k + "_rel"] = (
                    -(md(Lt[li], mu, P).min(1) - md(Lt[li], mu0, P0)[:, 0]),
                    -(md(Lh[li], mu, P).min(1) - md(Lh[li], mu0, P0)[:, 0]),
                )
    for a, b in [("L0_s0.5", "L1_s0.5"), ("L0pre_s0.5", "L1pre_s0.5"), ("L0_s0.9", "L1_s0.5")]:
        S[a + "+" + b] = (zs(*S[a]) + zs(*S[b]), zs(S[a][1], S[a][1]) + zs(S[b][1], S[b][1]))
    for k, (s, h) in S.items():
        res[k].append(figures(s, isk, (np.quantile(h, 0.05), spread_below_median(h, 1.5))))
print(f"{'score':30s} auroc  fpr95  acc1  rej1  acc15 rej15")
for k, v in sorted(res.items(), key=lambda kv: -np.mean([x[0] for x in kv[1]])):
    a = np.array(v).mean(0)
    print(f"{k:30s} " + "  ".join(f"{x:.3f}" for x in a))
