import numpy as np
import pytest

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.features import FeatureExtractor, FeatureSpec


def reference(lm: np.ndarray, part: str) -> np.ndarray:
    """Plain loops over landmarks and pairs, straight from the paper's definitions."""
    out = []
    for hand in lm:
        f: list[float] = []
        if part == "Raw":
            for j in range(21):
                f.extend(hand[j])
        elif part == "WristDiff":
            for j in range(1, 21):
                f.extend(hand[j] - hand[0])
        elif part == "WristEuclidean":
            for j in range(1, 21):
                f.append(float(np.sqrt(((hand[j] - hand[0]) ** 2).sum())))
        elif part == "AllDiff":
            for i in range(21):
                for j in range(i + 1, 21):
                    f.extend(hand[j] - hand[i])
        elif part == "AllEuclidean":
            for i in range(21):
                for j in range(i + 1, 21):
                    f.append(float(np.sqrt(((hand[j] - hand[i]) ** 2).sum())))
        out.append(f)
    return np.asarray(out, dtype=np.float64)


@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("part", ["Raw", "WristDiff", "WristEuclidean", "AllDiff", "AllEuclidean"])
def test_each_representation_matches_loop_reference(part, dims):
    lm = np.random.default_rng(1).uniform(0, 1, size=(7, 21, 3)).astype(np.float32)
    ext = FeatureExtractor(FeatureSpec.parse(part, dims=dims))
    got = ext(lm)
    want = reference(lm[:, :, :dims].astype(np.float64), part)
    assert got.shape == want.shape == (7, ext.spec.size)
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_sizes_match_the_paper():
    sizes = {
        p: FeatureSpec.parse(p).size
        for p in ["Raw", "WristDiff", "WristEuclidean", "AllDiff", "AllEuclidean"]
    }
    assert sizes == {"Raw": 42, "WristDiff": 40, "WristEuclidean": 20, "AllDiff": 420, "AllEuclidean": 210}
    assert FeatureSpec.parse().size == 670


def test_combination_concatenates_in_the_given_order():
    lm = np.random.default_rng(2).uniform(0, 1, size=(3, 21, 2)).astype(np.float32)
    got = FeatureExtractor(FeatureSpec.parse("AllEuclidean+WristDiff+AllDiff"))(lm)
    want = np.concatenate(
        [reference(lm, "AllEuclidean"), reference(lm, "WristDiff"), reference(lm, "AllDiff")], 1
    )
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_single_hand_and_batch_agree():
    lm = np.random.default_rng(3).uniform(0, 1, size=(5, 21, 3)).astype(np.float32)
    ext = FeatureExtractor()
    np.testing.assert_allclose(ext(lm[2]), ext(lm)[2:3], atol=1e-6)


def test_translation_invariance_of_default_and_scale_normalisation():
    lm = np.random.default_rng(4).uniform(0.2, 0.6, size=(4, 21, 2)).astype(np.float32)
    ext = FeatureExtractor()
    np.testing.assert_allclose(ext(lm), ext(lm + 0.3), atol=1e-5)
    scaled = FeatureExtractor(FeatureSpec.parse(normalization="scale"))
    centred = lm - lm[:, :1]
    np.testing.assert_allclose(scaled(centred), scaled(centred * 2.5), atol=1e-4)
    assert not np.allclose(ext(centred), ext(centred * 2.5), atol=1e-3)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((2, 20, 2)), "shape"),
        (np.zeros((21,)), "shape"),
        (np.zeros((0, 21, 2)), "empty"),
        (np.full((1, 21, 2), np.nan), "NaN"),
        (np.full((1, 21, 2), np.inf), "infinite"),
        (np.array([["a"] * 2] * 21), "numeric"),
    ],
)
def test_bad_landmarks_are_rejected_with_a_clear_message(bad, message):
    with pytest.raises(InvalidInputError, match=message):
        FeatureExtractor()(bad)


def test_unknown_feature_name_is_rejected():
    with pytest.raises(InvalidInputError, match="unknown feature 'Angles'"):
        FeatureSpec.parse("Raw+Angles")
    with pytest.raises(InvalidInputError, match="at most once"):
        FeatureSpec.parse("Raw+raw")
