import numpy as np

from ms_ros.core.metrics import misclassification
from ms_ros.core.trajectories import measurement_matrix, trajectories_from_W


def test_misclassification_is_invariant_to_label_permutation():
    truth = np.array([0, 0, 1, 1, 2, 2])
    assert misclassification([5, 5, 3, 3, 9, 9], truth) == 0.0
    assert misclassification([5, 5, 3, 3, 9, 3], truth) == 1 / 6


def test_outliers_count_as_errors():
    assert misclassification([0, -1, 1, 1], [0, 0, 1, 1]) == 0.25


def test_measurement_matrix_round_trip():
    X = np.random.default_rng(0).normal(size=(7, 11, 2))
    W = measurement_matrix(X)
    assert W.shape == (14, 11)
    assert np.array_equal(W[3], X[3, :, 0]) and np.array_equal(W[7 + 3], X[3, :, 1])
    assert np.array_equal(trajectories_from_W(W), X)


def test_a_true_object_that_shares_no_point_with_a_label_is_matched_with_none():
    from ms_ros.core.metrics import best_label_mapping
    # Object 2's last points: one unassigned, one taken by object 0's label; label 3 is
    # object 1's second group. Object 2 is given no label (not 3, which it never had).
    truth = np.array([0, 0, 0, 1, 1, 1, 1, 2, 2])
    pred = np.array([5, 5, 5, 7, 7, 7, 3, -1, 5])
    assert best_label_mapping(pred, truth) == {5: 0, 7: 1}
    assert misclassification(pred, truth) == 3 / 9
