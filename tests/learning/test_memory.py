import numpy as np
import pytest
from pydantic import ValidationError

from hagil_service.learning.memory import ExemplarMemory, MemoryConfig, herding_select, random_select


def herding_reference(f: np.ndarray, m: int) -> list[int]:
    mu = f.mean(0)
    chosen: list[int] = []
    for k in range(m):
        best, best_d = -1, np.inf
        for i in range(len(f)):
            if i in chosen:
                continue
            d = np.linalg.norm(mu - (f[chosen].sum(0) + f[i]) / (k + 1))
            if d < best_d:
                best, best_d = i, d
        chosen.append(best)
    return chosen


def test_herding_matches_the_greedy_definition():
    f = np.random.default_rng(0).normal(size=(60, 8))
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    assert herding_select(f, 7).tolist() == herding_reference(f, 7)


def test_herding_prefix_is_a_smaller_selection_and_mean_tracks():
    f = np.random.default_rng(1).normal(size=(80, 5))
    sel = herding_select(f, 10)
    assert herding_select(f, 4).tolist() == sel[:4].tolist()
    herd_err = np.linalg.norm(f[sel].mean(0) - f.mean(0))
    rand_err = np.mean(
        [
            np.linalg.norm(f[np.random.default_rng(s).choice(80, 10, replace=False)].mean(0) - f.mean(0))
            for s in range(50)
        ]
    )
    assert herd_err < rand_err


def test_random_selection_is_deterministic_under_a_seed():
    a = random_select(5, 100, np.random.default_rng(3))
    b = random_select(5, 100, np.random.default_rng(3))
    assert a.tolist() == b.tolist() and len(set(a.tolist())) == 5


def test_total_budget_shrinks_old_classes():
    mem = ExemplarMemory(MemoryConfig(per_class=None, total=12))
    for c in range(2):
        mem.add_class(
            c, np.arange(60, dtype=np.float32).reshape(20, 3) + c, np.zeros((20, 21, 2)), np.arange(6)
        )
    mem.shrink_to_budget()
    assert len(mem) == 12
    mem.add_class(2, np.zeros((20, 3), np.float32), np.zeros((20, 21, 2)), np.arange(4))
    mem.shrink_to_budget()
    assert [len(mem.features[c]) for c in mem.classes] == [4, 4, 4]
    x, y = mem.arrays()
    assert x.shape == (12, 3) and y.tolist() == [0] * 4 + [1] * 4 + [2] * 4


def test_memory_config_needs_exactly_one_budget():
    with pytest.raises(ValidationError):
        MemoryConfig(per_class=5, total=10)
    with pytest.raises(ValidationError):
        MemoryConfig(per_class=None, total=None)
