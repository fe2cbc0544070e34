"""Canonical pose: a mirrored, rotated or scaled copy of a real hand gives the same features."""

from __future__ import annotations

import numpy as np
import pytest

from hagil_service.learning.features import FeatureExtractor, FeatureSpec
from hagil_service.learning.features.canonical import (
    Invariance,
    canonicalize,
    chirality,
    mirror_image,
    rotate_about_wrist,
    scale_about_wrist,
)


def _hands(n: int = 16) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.8, size=(n, 21, 3)).astype(np.float32)
    base[:, 0, :2] = 0.5  # wrist
    base[:, [5, 9, 13, 17], 1] = 0.3  # finger bases above the wrist
    base[:, 5, 0], base[:, 17, 0] = 0.4, 0.6
    return base


def test_mirror_rotation_scale_give_the_same_canonical_hand() -> None:
    lm = _hands()
    inv = Invariance(True, True, True)
    ref = canonicalize(lm, inv)
    rng = np.random.default_rng(1)
    for moved in (
        mirror_image(lm),
        rotate_about_wrist(lm, rng.uniform(-180, 180, len(lm))),
        scale_about_wrist(lm, rng.uniform(0.5, 2.0, len(lm))),
        rotate_about_wrist(mirror_image(lm), rng.uniform(-45, 45, len(lm))),
    ):
        np.testing.assert_allclose(canonicalize(moved, inv)[:, :, :2], ref[:, :, :2], atol=1e-4)


def test_each_invariance_only_removes_its_own_nuisance() -> None:
    lm = _hands()
    mirror_only = FeatureExtractor(FeatureSpec.parse(invariance="mirror"))
    assert np.allclose(mirror_only(mirror_image(lm)), mirror_only(lm), atol=1e-4)
    # a rotation still changes the features when only mirror is ignored
    assert not np.allclose(
        mirror_only(rotate_about_wrist(lm, np.full(len(lm), 40.0))), mirror_only(lm), atol=1e-2
    )
    plain = FeatureExtractor(FeatureSpec.parse())
    assert not np.allclose(plain(mirror_image(lm)), plain(lm), atol=1e-2)
    assert chirality(mirror_image(lm)).tolist() == (-chirality(lm)).tolist()


def test_invariance_round_trips_and_refuses_unknown_words() -> None:
    spec = FeatureSpec.parse(invariance="scale+mirror")
    assert spec.invariance.name == "mirror+scale"
    assert FeatureSpec.from_dict(spec.to_dict()) == spec
    assert "invariance" not in FeatureSpec.parse().to_dict()  # old specs read the same
    assert Invariance.parse("all") == Invariance(True, True, True)
    with pytest.raises(Exception, match="unknown invariance 'tilt'"):
        FeatureSpec.parse(invariance="tilt")


@pytest.mark.parametrize("words", ["all", "mirror", "rotation", "scale", "mirror+rotation", "rotation+scale"])
@pytest.mark.parametrize("dims", [2, 3])
def test_one_hand_takes_the_same_pose_as_in_a_batch(words: str, dims: int) -> None:
    """Predict's one-hand path (Python scalars, one matrix) is the batch's arithmetic."""
    lm = _hands(24)[:, :, :dims]
    lm[::3] = mirror_image(lm[::3])  # both chiralities
    inv = Invariance.parse(words)
    batch = canonicalize(lm, inv)
    for i in range(len(lm)):
        one = canonicalize(lm[i : i + 1], inv)
        assert one.shape == (1, 21, dims) and one.dtype == batch.dtype
        assert np.abs(one - batch[i : i + 1]).max() <= 1e-5
