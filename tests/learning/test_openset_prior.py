"""The shipped open-set prior: its spaces, their tables, and how a model picks one."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError
from service_helpers import LANDMARKS, requires_landmarks

from hagil_service.config import ModelSettings
from hagil_service.learning.data import load_dataset
from hagil_service.learning.embedding.shipped import hand_v1
from hagil_service.learning.learner import LearnerConfig
from hagil_service.learning.openset.calibration import calibrate_prior
from hagil_service.learning.openset.scores import (
    FEATURE_SPACE,
    PRIOR_PATH,
    PriorSpace,
    prior_space,
    prior_spaces,
    prior_threshold,
)


def test_the_hand_v1_table_was_fitted_for_the_shipped_weights():
    """Retraining hand-v1 without re-running scripts/openset_prior/fit.py would leave thresholds of
    another embedding's scores: this fails first."""
    table = json.loads(PRIOR_PATH.read_text())["spaces"]["hand-v1"]
    assert table["fitted_on"]["shipped_weights_sha256"] == hand_v1().weights_hash
    fitted = table["fitted_on"]["quantiles"]
    assert "pretrained on borisgraudt_asl_letters, kazuhito00_keypoints only" in fitted


def test_each_space_has_its_own_thresholds_in_the_unit_range():
    assert prior_spaces() == [FEATURE_SPACE, "hand-v1"]
    for shots in (None, 1, 5, 20):
        features, embedded = prior_threshold(0.95, shots), prior_threshold(0.95, shots, "hand-v1")
        assert -1.0 < embedded < 1.0 and -1.0 < features < 1.0 and embedded != features
        assert prior_threshold(0.5, shots, "hand-v1") > embedded  # a stricter target, a higher bar
    with pytest.raises(ValueError, match="no table for the space 'hand-v2'"):
        prior_threshold(0.95, 5, "hand-v2")


def test_service_models_default_to_hand_v1_and_refuse_a_space_without_a_table():
    assert ModelSettings().open_set_space == "hand-v1"
    assert LearnerConfig().open_set_space == FEATURE_SPACE  # versions saved before keep their space
    with pytest.raises(ValidationError, match=r"open_set_space 'hand-v2'.*'features', 'hand-v1'"):
        ModelSettings(open_set_space="hand-v2")


@requires_landmarks
def test_embedding_space_from_features_equals_from_landmarks_and_is_its_cl2n():
    """The scorer's shortcut (reuse the model's features) and the landmarks path are one space."""
    lm = load_dataset(LANDMARKS.parent).landmarks[:400, :, :2]
    space, emb = prior_space("hand-v1"), hand_v1()
    direct = emb.embed(lm) - emb.centre
    direct /= np.linalg.norm(direct, axis=1, keepdims=True)
    assert np.abs(space.embed(lm) - direct).max() < 1e-5
    assert np.abs(space.unit_of_features(space.extractor(lm)) - space.embed(lm)).max() == 0.0
    assert space.spec == prior_space().spec and len(space.layers) == 2 and not prior_space().layers
    same = PriorSpace.of_embedding(emb)
    assert np.abs(same.class_means([lm[:5], lm[5:9]]) - space.class_means([lm[:5], lm[5:9]])).max() == 0.0


def test_few_held_out_hands_lower_the_prior_only_when_half_of_them_fall_below_it():
    """One odd teacher photo keeps the shipped threshold; half the teachers' own hands below it (hands
    from another pipeline than the shipped data's) brings it down to them."""
    prior = prior_threshold(0.95, 5, "hand-v1")
    above = prior + 0.1
    one_odd = calibrate_prior(np.array([above, above, above, prior - 0.3]), 0.95, 2.0, 5, "hand-v1")
    assert one_odd.threshold == prior and one_odd.own_rejected == 0.25 and one_odd.space == "hand-v1"
    shifted = calibrate_prior(np.array([above, prior - 0.2, prior - 0.25]), 0.95, 2.0, 5, "hand-v1")
    assert shifted.threshold < prior - 0.25 and shifted.own_rejected == 0.0 and shifted.prior == prior
    lone = calibrate_prior(np.array([prior - 0.3]), 0.95, 2.0, 5, "hand-v1")
    assert lone.threshold == prior  # one hand is no evidence either way
