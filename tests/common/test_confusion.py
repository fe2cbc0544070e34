"""The one confusion matrix (experiments, reproduce and Evaluate all use it)."""

from __future__ import annotations

import numpy as np

from hagil_service.common.confusion import confusion_matrix
from hagil_tools.experiments import confusion_matrix as experiments_confusion_matrix


def test_rows_are_true_classes_and_columns_predictions():
    cm = confusion_matrix(np.array([0, 1, 1, 2, 2]), np.array([0, 2, 1, 2, 2]), 4)
    expected = np.zeros((4, 4), np.int64)
    expected[0, 0], expected[1, 2], expected[1, 1], expected[2, 2] = 1, 1, 1, 2
    np.testing.assert_array_equal(cm, expected)
    assert experiments_confusion_matrix is confusion_matrix
