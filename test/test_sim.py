"""The robust shape-interaction segmenter `sim` and its helpers (spectral, subspace, missing)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.core import registry
from ms_ros.core.io import load_trajectories
from ms_ros.core.metrics import misclassification
from ms_ros.core.missing import complete_low_rank, drop_runs
from ms_ros.core.sim import RobustSIMSegmenter
from ms_ros.core.spectral import kmeans, normalized_cut, powered_affinity, spectral_clustering
from ms_ros.core.subspace import affine_subspace_distances, subspace_silhouette


def rigid_scene(n_objects, points=50, F=20, noise=0.5, seed=0):
    """X (F, N, 2) pixels and labels of n rigid bodies tumbling in front of an affine camera."""
    rng = np.random.default_rng(seed)
    Xs, labels = [], []
    for j in range(n_objects):
        shape = rng.normal(scale=40.0, size=(points, 3))
        axis = rng.normal(size=3)
        spin = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0.03, 0.08))
        R = Rotation.from_rotvec(rng.normal(scale=0.5, size=3))
        start, velocity = rng.uniform(100, 500, 2), rng.normal(scale=4.0, size=2)
        frames = []
        for f in range(F):
            # Weak-perspective camera: scaled orthographic projection of the rotated body.
            uv = 1.2 * R.apply(shape)[:, :2] + start + f * velocity
            frames.append(uv)
            R = spin * R
        Xs.append(np.stack(frames))
        labels.append(np.full(points, j))
    X = np.concatenate(Xs, axis=1)
    X += rng.normal(scale=noise, size=X.shape)
    return X, np.concatenate(labels)


@pytest.mark.parametrize('n', [2, 3])
def test_rigid_bodies_segmented_with_n_given(n):
    X, truth = rigid_scene(n, seed=n)
    model = RobustSIMSegmenter(n_objects=n).fit(X)
    assert misclassification(model.labels_, truth) <= 0.01
    assert model.n_objects_ == n
    assert 2 * n <= model.rank_ <= 4 * n


@pytest.mark.parametrize('n', [2, 3])
def test_number_of_objects_estimated(n):
    X, truth = rigid_scene(n, seed=10 + n)
    model = RobustSIMSegmenter().fit(X)
    assert model.n_objects_ == n
    assert misclassification(model.labels_, truth) <= 0.01


def test_single_body_is_one_object():
    X, _ = rigid_scene(1, points=80, seed=4)
    model = RobustSIMSegmenter().fit(X)
    assert model.n_objects_ == 1
    assert (model.labels_ == 0).mean() >= 0.97


@pytest.mark.parametrize('n, given', [(2, True), (3, True), (2, False)])
def test_missing_data_in_contiguous_runs(n, given):
    X, truth = rigid_scene(n, points=60, F=24, seed=20 + n)
    Xm = drop_runs(X, 0.3, rng=1)
    observed = np.isfinite(Xm).all(axis=2)
    assert 0.25 < 1 - observed.mean() < 0.35
    model = RobustSIMSegmenter(n_objects=n if given else None).fit(Xm)
    assert model.n_objects_ == n
    assert misclassification(model.labels_, truth) <= 0.03
    assert (model.labels_ >= 0).all()


def test_trajectory_seen_once_is_unassigned_and_the_rest_labelled():
    X, truth = rigid_scene(2, seed=5)
    X[1:, 3] = np.nan      # seen in one frame only
    X[:, 7] = np.nan       # never seen
    labels = RobustSIMSegmenter(n_objects=2).fit_predict(X)
    assert labels[3] == -1 and labels[7] == -1
    keep = np.ones(len(labels), dtype=bool)
    keep[[3, 7]] = False
    assert misclassification(labels[keep], truth[keep]) == 0.0


def test_gross_outlier_trajectories_are_labelled_minus_one():
    X, truth = rigid_scene(2, seed=6)
    rng = np.random.default_rng(0)
    junk = rng.uniform(0, 600, size=(X.shape[0], 4, 2))
    Xo = np.concatenate([X, junk], axis=1)
    labels = RobustSIMSegmenter(n_objects=2).fit_predict(Xo)
    assert (labels[-4:] == -1).all()
    assert misclassification(labels[:-4], truth) <= 0.01


def test_learned_attributes_follow_the_estimator_contract():
    X, _ = rigid_scene(2, seed=7)
    model = registry.make_segmenter('sim', n_objects=2)
    assert model.fit(X) is model
    N = X.shape[1]
    assert model.labels_.shape == (N,) and set(model.labels_) == {0, 1}
    assert model.affinity_.shape == (N, N)
    assert np.allclose(model.affinity_, model.affinity_.T) and (model.affinity_ >= 0).all()
    assert model.V_.shape == (N, model.rank_)
    assert np.allclose(np.linalg.norm(model.V_, axis=1), 1.0)
    # Objects are numbered by decreasing size, deterministically.
    assert np.array_equal(model.fit_predict(X), model.labels_)
    counts = np.bincount(model.labels_)
    assert counts[0] >= counts[1]


def test_affinity_and_spectral_clustering_split_block_structure():
    V = np.zeros((6, 2))
    V[:3, 0] = 1.0
    V[3:, 1] = 2.0
    A = powered_affinity(V, alpha=3)
    assert np.array_equal(A, np.kron(np.eye(2), np.ones((3, 3))))
    labels, _ = spectral_clustering(A + 1e-3, 2, rng=0)
    assert len(set(labels[:3])) == 1 and len(set(labels[3:])) == 1 and labels[0] != labels[3]
    assert normalized_cut(A, np.array([0, 0, 0, 1, 1, 1])) == 0.0
    assert normalized_cut(A + 1.0, np.array([0, 0, 0, 1, 1, 1])) > 0.5


def test_kmeans_recovers_separated_blobs():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    truth = np.repeat(np.arange(3), 30)
    Y = centres[truth] + rng.normal(size=(90, 2))
    assert misclassification(kmeans(Y, 3, rng), truth) == 0.0


def test_subspace_silhouette_prefers_the_true_grouping():
    X, truth = rigid_scene(2, seed=8)
    W = np.concatenate([X[:, :, 0], X[:, :, 1]])
    good = subspace_silhouette(affine_subspace_distances(W, truth, 2), truth)
    swapped = truth.copy()
    swapped[:10] = 1 - swapped[:10]
    bad = subspace_silhouette(affine_subspace_distances(W, swapped, 2), swapped)
    assert good > 0.95 and bad < good - 0.1


def test_low_rank_completion_recovers_missing_entries():
    rng = np.random.default_rng(1)
    W = rng.normal(size=(30, 4)) @ rng.normal(size=(4, 80))
    observed = rng.random(W.shape) > 0.3
    Z = complete_low_rank(np.where(observed, W, np.nan), observed, 4)
    assert np.array_equal(Z[observed], W[observed])
    assert np.abs(Z - W).max() < 1e-4 * np.abs(W).max()


def test_bad_arguments_are_value_errors():
    X, _ = rigid_scene(2, seed=9)
    with pytest.raises(ValueError):
        RobustSIMSegmenter(n_objects=0).fit(X)
    with pytest.raises(ValueError):
        RobustSIMSegmenter().fit(X[:, :, 0])


HOPKINS_FILES = ['1R2RCR_g12_truth.mat', '2T3RCRTP_truth.mat', 'cars2_06_truth.mat', 'articulated_truth.mat']


@pytest.mark.parametrize('name', HOPKINS_FILES)
def test_hopkins_sequences_with_n_given(hopkins_dir, name):
    traj = load_trajectories(hopkins_dir / name)
    labels = RobustSIMSegmenter(n_objects=traj.n_objects_truth).fit_predict(traj.X)
    assert misclassification(labels, traj.truth) <= 0.05



def test_warm_start_keeps_a_good_previous_labelling():
    X, truth = rigid_scene(3, seed=12)
    init = truth.copy()
    init[:5] = -1           # features new in this window
    model = RobustSIMSegmenter(n_objects=3).fit(X, init_labels=init)
    assert misclassification(model.labels_, truth) == 0.0
    # A bad warm start loses against the spectral candidates.
    rng = np.random.default_rng(0)
    labels = RobustSIMSegmenter(n_objects=3).fit_predict(X, init_labels=rng.integers(0, 3, truth.size))
    assert misclassification(labels, truth) <= 0.01


def test_warm_start_rank_narrows_the_scan_and_keeps_the_result():
    X, truth = rigid_scene(2, seed=13)
    cold = RobustSIMSegmenter().fit(X)
    init = cold.labels_.copy()
    init[:4] = -1
    warm = RobustSIMSegmenter().fit(X, init_labels=init, init_rank=cold.rank_)
    assert warm.n_objects_ == 2 and misclassification(warm.labels_, truth) <= 0.01
    # Three ranks per k around the previous rank per object, instead of 2k..4k.
    assert len(warm.scores_) < len(cold.scores_)
    assert all(abs(r - cold.rank_ * k / 2) <= 1.5 for k, r in warm.scores_)
    # Without init_labels the rank hint means nothing and is ignored.
    assert RobustSIMSegmenter().fit(X, init_rank=cold.rank_).scores_.keys() == cold.scores_.keys()


def test_many_trajectories_use_nystrom_landmarks_and_stay_accurate():
    X, truth = rigid_scene(2, points=150, F=20, seed=14)
    exact = RobustSIMSegmenter(n_objects=2).fit(X)
    approx = RobustSIMSegmenter(n_objects=2, max_dense=200, n_landmarks=120).fit(X)
    assert misclassification(approx.labels_, truth) <= 0.01
    assert np.array_equal(approx.labels_, exact.labels_)
    assert approx.affinity_.shape == (300, 300)
