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


def _moving_camera_window(frames=26):
    """W (2F x N) and truth of the moving-camera scene's tracks complete over the first frames."""
    from ms_ros.synth.bags import FeatureTracks
    from ms_ros.synth.scenes import build_scene
    scene = build_scene('moving-camera', seed=26)
    tracks = FeatureTracks(scene, np.random.default_rng([scene.seed, 0xFEA7]))
    steps = [tracks.step(k) for k in range(frames)]
    common = set(np.asarray(steps[0][0]).tolist())
    for ids, *_ in steps:
        common &= set(np.asarray(ids).tolist())
    ids = np.array(sorted(common))
    X = np.stack([uv[np.searchsorted(np.asarray(f_ids), ids)] for f_ids, uv, *_ in steps])
    truth = np.asarray(steps[-1][3])[np.searchsorted(np.asarray(steps[-1][0]), ids)]
    return np.concatenate([X[..., 0], X[..., 1]], axis=0), X[-1], truth


def test_a_flat_background_lets_go_of_the_part_of_a_box_it_captured():
    # Under a moving camera the static background is a plane whose spare subspace direction
    # can hold one side of a box: K-subspaces, moving one trajectory at a time, stays there.
    W, uv, truth = _moving_camera_window()
    k = 3

    def cost(lab):
        return subspace.total_distance(subspace.affine_subspace_distances(W, lab, k, 3), lab)
    for box, side in ((1, -1), (2, 1)):
        start = truth.copy()
        members = np.flatnonzero(truth == box)
        u = uv[members, 0]
        start[members[side * (u - np.median(u)) > 0.5 * u.std()]] = 0    # that side in the background
        stuck, stuck_cost = ksubspaces.refine_labels(W, start, k, 3)
        assert misclassification(stuck, truth) >= 0.02
        released = ksubspaces.release_captured(W, stuck, k, 3)
        assert misclassification(released, truth) <= 0.005
        assert cost(released) < stuck_cost


def test_release_keeps_a_labelling_with_nothing_captured():
    W, _, truth = _moving_camera_window()
    np.testing.assert_array_equal(ksubspaces.release_captured(W, truth, 3, 3), truth)
