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


def test_a_junk_trajectory_that_takes_a_direction_of_its_group_is_flagged_by_its_leverage():
    # The window of the test above, labelled as the clustering left it on an AVX2 machine:
    # junk 102 bends group 0's least-squares 3-D subspace to itself (leverage 0.98), fits it
    # best of all, and the trim by own distance alone keeps it.
    from ms_ros.core.subspace import flag_outliers, subspace_leverage
    X, truth = rigid_scene(2, seed=6)
    junk = np.random.default_rng(0).uniform(0, 600, size=(X.shape[0], 4, 2))
    Xo = np.concatenate([X, junk], axis=1)
    W = np.concatenate([Xo[:, :, 0], Xo[:, :, 1]])
    labels = np.concatenate([truth, [1, 1, 0, 1]])
    clean = subspace_leverage(W[:, :-4], truth == 0, 3)
    assert clean.max() < 0.3 and np.isclose(clean.sum(), 3.0)
    flagged = flag_outliers(W, labels, 2, 3, 100.0)
    assert (flagged[-4:] == -1).all() and (flagged[:-4] == truth).all()
    assert flag_outliers(W, labels, 2, 3, 100.0, max_leverage=np.inf)[-2] == 0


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


# -- fast paths: each must give what the plain computation gives --------------------------------

def _reference_top(A, k):
    """Top-k eigenpairs of D^-1/2 A D^-1/2 from a full dense decomposition."""
    d = A.sum(axis=1, dtype=float)
    M = A.astype(float) / np.sqrt(np.outer(d, d))
    w, U = np.linalg.eigh(M)
    return w[::-1][:k], U[:, ::-1][:, :k]


def _subspace_gap(U, V):
    """Largest principal-angle sine between the column spans of U and V (orthonormal columns)."""
    return np.linalg.norm(V - U @ (U.T @ V), 2)


@pytest.mark.parametrize('n, points', [(2, 80), (3, 60), (2, 40)])
def test_batched_eigenvectors_match_a_full_decomposition(n, points):
    from ms_ros.core.spectral import batched_normalized_top_eigenvectors, right_singular_vectors
    X, _ = rigid_scene(n, points=points, noise=2.0, seed=30 + n)
    W = np.concatenate([X[:, :, 0], X[:, :, 1]])
    _, Vt = right_singular_vectors(W - W.mean(axis=1, keepdims=True))
    ranks = range(2 * n, 4 * n + 1)
    A = np.stack([powered_affinity(Vt[:r].T, 3.0, out=np.empty((W.shape[1],) * 2, np.float32))
                  for r in ranks])
    w, U = batched_normalized_top_eigenvectors(A, n)
    assert w.shape == (len(ranks), n) and U.shape == (len(ranks), W.shape[1], n)
    for i in range(len(ranks)):
        w_ref, U_ref = _reference_top(A[i], n)
        assert np.allclose(w[i], w_ref, atol=1e-5)
        assert _subspace_gap(U[i], U_ref) < 1e-3
        assert np.allclose(U[i].T @ U[i], np.eye(n), atol=1e-5)


def test_batched_eigenvectors_find_repeated_eigenvalues_and_fall_back():
    from ms_ros.core.spectral import batched_normalized_top_eigenvectors
    # Three exactly separated groups: eigenvalue 1 three times, which one Krylov sequence
    # cannot see (the solver renews exhausted directions at random).
    truth = np.repeat(np.arange(3), 50)
    A = (truth[:, None] == truth[None, :]).astype(np.float32)
    w, U = batched_normalized_top_eigenvectors(A[None], 3)
    assert np.allclose(w[0], 1.0, atol=1e-5)
    indicators = (truth[:, None] == np.arange(3)).astype(float) / np.sqrt(50)
    assert _subspace_gap(U[0], indicators) < 1e-4
    # Too few Krylov vectors allowed: the ARPACK path answers, with the same subspace.
    X, _ = rigid_scene(2, points=80, noise=2.0, seed=33)
    V = np.linalg.svd(np.concatenate([X[:, :, 0], X[:, :, 1]]) - 0, full_matrices=False)[2][:6].T
    B = powered_affinity(V, 3.0)[None].astype(np.float32)
    w2, U2 = batched_normalized_top_eigenvectors(B, 2, max_dim=3)
    w_ref, U_ref = _reference_top(B[0], 2)
    assert np.allclose(w2[0], w_ref, atol=1e-5) and _subspace_gap(U2[0], U_ref) < 1e-3


def test_batched_kmeans_is_the_sequential_kmeans():
    from ms_ros.core.spectral import _kmeans_pp, _lloyd, normalize_rows
    rng = np.random.default_rng(5)
    for trial in range(40):
        k = 2 + trial % 3
        N = int(rng.integers(k, 300))
        Y = normalize_rows(rng.normal(size=(k, k))[rng.integers(0, k, N)] + 0.7 * rng.normal(size=(N, k)))
        if trial % 10 == 9:
            Y[:] = Y[0]                      # one distinct point: the degenerate branches
        seed = int(rng.integers(1 << 31))
        r_new, r_ref = np.random.default_rng(seed), np.random.default_rng(seed)
        best, best_cost = None, np.inf
        for _ in range(3):
            out = _lloyd(Y, _kmeans_pp(Y, k, r_ref), 50)
            if out is not None and out[1] < best_cost:
                best, best_cost = out
        labels = kmeans(Y, k, r_new)
        if best is not None:
            assert np.array_equal(labels, best)
        else:
            assert labels.shape == (N,) and labels.max() < k
        # Both consumed the same random numbers.
        assert r_new.random() == r_ref.random()


@pytest.mark.parametrize('degenerate', [False, True])
def test_kmeans_many_is_kmeans_call_after_call(degenerate):
    from ms_ros.core.spectral import _kmeans_sequential, kmeans_many, normalize_rows
    rng = np.random.default_rng(6)
    Ys = []
    for i in range(7):
        k = 2 + i % 3
        N = int(rng.integers(30, 200))
        centres = rng.normal(size=(k, k))
        Ys.append(normalize_rows(centres[rng.integers(0, k, N)] + 0.5 * rng.normal(size=(N, k))))
    if degenerate:
        Ys[3][:] = Ys[3][0]          # its seeding draws differently: the whole batch is replayed
    Ys.append(np.ones((1, 2)))        # fewer points than clusters: no draws at all
    r_new, r_ref = np.random.default_rng(9), np.random.default_rng(9)
    many = kmeans_many(Ys, r_new)
    for Y, labels in zip(Ys, many):
        assert np.array_equal(labels, _kmeans_sequential(Y, Y.shape[1], r_ref, 3, 50))
    assert r_new.random() == r_ref.random()


def test_subspace_fast_paths_match_the_plain_computation():
    import scipy.linalg
    from ms_ros.core.subspace import flag_outliers, top_eigenvectors
    rng = np.random.default_rng(2)
    for m in (4, 12, 50):
        C = rng.normal(size=(m, m + 7))
        S = C @ C.T
        ref = scipy.linalg.eigh(S, subset_by_index=[m - 3, m - 1], driver='evr')[1]
        assert np.array_equal(top_eigenvectors(S, 3), ref)
    X, truth = rigid_scene(2, seed=40)
    W = np.concatenate([X[:, :, 0], X[:, :, 1]])
    D = affine_subspace_distances(W, truth, 2)
    for j in range(2):
        # Squared distance to the group's mean + span of its top-3 principal directions.
        G = W[:, truth == j]
        mu = G.mean(axis=1, keepdims=True)
        U = np.linalg.svd(G - mu, full_matrices=False)[0][:, :3]
        R = W - mu
        expected = (R ** 2).sum(axis=0) - ((U.T @ R) ** 2).sum(axis=0)
        assert np.allclose(D[j], np.maximum(expected, 0), rtol=1e-6, atol=1e-6 * expected.max())
    # Remembered group fits: a permuted labelling refits nothing and gives the same rows.
    fits = {}
    first = affine_subspace_distances(W, truth, 2, fits=fits)
    assert np.array_equal(first, D) and len(fits) == 2
    assert np.array_equal(affine_subspace_distances(W, 1 - truth, 2, fits=fits), D[::-1])
    assert len(fits) == 2
    observed = rng.random(W.shape) > 0.2
    Dm = affine_subspace_distances(W, truth, 2, observed=observed)
    assert np.array_equal(affine_subspace_distances(W, 1 - truth, 2, observed=observed, fits=fits), Dm[::-1])
    assert len(fits) == 4
    # Passing the known distances changes nothing but the time.
    Xo = np.concatenate([X, rng.uniform(0, 600, size=(X.shape[0], 3, 2))], axis=1)
    Wo = np.concatenate([Xo[:, :, 0], Xo[:, :, 1]])
    labels = np.concatenate([truth, [0, 1, 0]])
    plain = flag_outliers(Wo, labels, 2, 3, 100.0)
    given = flag_outliers(Wo, labels, 2, 3, 100.0, D=affine_subspace_distances(Wo, labels, 2))
    assert np.array_equal(plain, given)
    assert plain[-3] == -1 and plain[-1] == -1 and (plain[:-3] == truth).all()
