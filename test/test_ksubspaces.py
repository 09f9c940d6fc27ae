"""K-subspaces refinement: puts misassigned trajectories back, never makes the objective worse."""
import numpy as np

from ms_ros.core import ksubspaces, subspace
from ms_ros.core.metrics import misclassification


def _two_objects(rng, F=12, n=(60, 50), noise=0.3):
    """2F x N trajectories of two rigid bodies under an affine camera (eq. 1), and the truth."""
    cols, truth = [], []
    for k, count in enumerate(n):
        M = rng.normal(size=(2 * F, 3)) * 20
        t = rng.normal(size=(2 * F, 1)) * 50
        S = rng.normal(size=(3, count))
        cols.append(M @ S + t)
        truth += [k] * count
    W = np.concatenate(cols, axis=1)
    return W + rng.normal(scale=noise, size=W.shape), np.array(truth)


def test_refine_returns_misassigned_trajectories():
    rng = np.random.default_rng(0)
    W, truth = _two_objects(rng)
    labels = truth.copy()
    wrong = rng.choice(truth.size, 8, replace=False)
    labels[wrong] = 1 - labels[wrong]
    D = subspace.affine_subspace_distances(W, labels, 2, 3)
    before = ksubspaces.total_distance(D, labels)
    refined, cost = ksubspaces.refine_labels(W, labels, 2)
    assert misclassification(labels, truth) > 0.05
    assert misclassification(refined, truth) == 0.0
    assert cost < before


def test_outliers_stay_outliers_and_good_labels_are_kept():
    rng = np.random.default_rng(1)
    W, truth = _two_objects(rng)
    labels = truth.copy()
    labels[:3] = -1
    refined, _ = ksubspaces.refine_labels(W, labels, 2)
    assert (refined[:3] == -1).all()
    assert np.array_equal(refined[3:], truth[3:])
    assert np.array_equal(ksubspaces.refine_if_better(W, truth, 2), truth)


def test_a_group_too_small_to_fit_leaves_the_labels_alone():
    rng = np.random.default_rng(2)
    W, truth = _two_objects(rng)
    labels = np.zeros_like(truth)
    labels[:3] = 1                       # 3 members: fewer than d + 2, the subspace cannot be checked
    refined, cost = ksubspaces.refine_labels(W, labels, 2)
    assert np.array_equal(refined, labels) and cost == np.inf
