"""Costeira & Kanade 1998 multibody factorization: the paper's experiment and its parts."""
import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

from ms_ros.core.block_detection import detect_blocks, rank_jump_columns
from ms_ros.core.factorization import CosteiraKanadeSegmenter
from ms_ros.core.greedy_sort import energy_profile, greedy_sort
from ms_ros.core.metrics import misclassification
from ms_ros.core.rank import noise_energy, rank_from_singular_values
from ms_ros.core.registry import make_segmenter


def rotating_body(rng, S, F, image=512.0):
    """(F, P, 2) orthographic image of shape S rotating about its centroid, translating slightly."""
    S = S - S.mean(axis=1, keepdims=True)
    t = np.arange(F) / (F - 1)
    w0 = rng.normal(size=3)
    w0 *= np.deg2rad(rng.uniform(120, 240)) / np.linalg.norm(w0)
    rotvec = np.outer(t, w0) + np.outer(t ** 2, rng.normal(size=3) * np.deg2rad(90))
    R = (Rotation.from_rotvec(rotvec) * Rotation.random(random_state=rng.integers(1 << 31))).as_matrix()
    # A small random-walk translation: the objects stay intermingled in the image.
    c = image / 2 + rng.uniform(-20, 20, 2) + np.cumsum(rng.normal(scale=2.0, size=(F, 2)), axis=0)
    return np.einsum('fij,jp->fpi', R[:, :2], S) + c[:, None, :]


def paper_scene(seed, F=100, noise_var=1.0, size=200.0):
    """Section 6.1: a plane of 33 points and 3-D bodies of 49 and 36, 1 pixel^2 noise, shuffled.

    The paper gives no image scale; objects here span about 200 pixels of a 512-pixel image.
    """
    rng = np.random.default_rng(seed)
    plane = np.vstack([rng.uniform(-size / 2, size / 2, (2, 33)), np.zeros((1, 33))])
    shapes = [plane, rng.uniform(-size / 2, size / 2, (3, 49)), rng.uniform(-size / 2, size / 2, (3, 36))]
    X = np.concatenate([rotating_body(rng, S, F) for S in shapes], axis=1)
    labels = np.repeat([0, 1, 2], [33, 49, 36])
    X = X + rng.normal(scale=np.sqrt(noise_var), size=X.shape)
    perm = rng.permutation(labels.size)
    return X[:, perm], labels[perm]


def test_paper_synthetic_experiment_section_6_1():
    results = []
    for seed in range(5):
        X, truth = paper_scene(seed)
        seg = make_segmenter('factorization').fit(X)
        results.append((seed, seg.rank_, seg.n_objects_, misclassification(seg.labels_, truth)))
        # Total rank 4 + 4 + 3 = 11; the weakest translation component can sink into the noise.
        assert seg.rank_ in (10, 11), results
        assert sum(seg.block_ranks_) == seg.rank_
    perfect = [r for r in results if r[2] == 3 and r[3] == 0.0]
    assert len(perfect) >= 4, results


def test_noise_free_scene_gives_exact_rank_and_blocks():
    X, truth = paper_scene(0, noise_var=0.0)
    seg = CosteiraKanadeSegmenter(sigma=0.01).fit(X)
    assert seg.rank_ == 11
    assert sorted(seg.block_ranks_) == [3, 4, 4]
    assert misclassification(seg.labels_, truth) == 0.0
    assert seg.Q_.shape == (118, 118)
    np.testing.assert_allclose(seg.Q_ @ seg.Q_, seg.Q_, atol=1e-9)     # Q is a projector
    assert sorted(seg.order_) == list(range(118))
    assert seg.energy_profile_[-1] == pytest.approx(11.0)              # eq. 51
    Qs = seg.sorted_Q_
    # Sorted Q is block diagonal: no interaction across the detected blocks.
    for a, b in zip(seg.block_bounds_[:-2], seg.block_bounds_[1:-1]):
        assert np.abs(Qs[a:b, b:]).max() < 1e-6


def test_given_n_objects_gives_exactly_n_blocks():
    X, truth = paper_scene(1)
    for n in (2, 3):
        seg = CosteiraKanadeSegmenter(n_objects=n).fit(X)
        assert seg.n_objects_ == n == len(np.unique(seg.labels_))
        assert 2 * n <= seg.rank_ <= 4 * n
    assert misclassification(seg.labels_, truth) == 0.0


def test_linear_and_planar_objects_section_8():
    rng = np.random.default_rng(3)
    line = np.outer([1.0, 0.5, -0.3], rng.uniform(-100, 100, 30))
    plane = np.vstack([rng.uniform(-100, 100, (2, 40)), np.zeros((1, 40))])
    body = rng.uniform(-100, 100, (3, 40))
    X = np.concatenate([rotating_body(rng, S, 60) for S in (line, plane, body)], axis=1)
    truth = np.repeat([0, 1, 2], [30, 40, 40])
    seg = CosteiraKanadeSegmenter(sigma=0.05).fit(X + rng.normal(scale=0.05, size=X.shape))
    assert seg.rank_ == 9
    assert misclassification(seg.labels_, truth) == 0.0
    rank_of = {int(np.bincount(truth[seg.labels_ == k]).argmax()): r for k, r in enumerate(seg.block_ranks_)}
    assert rank_of == {0: 2, 1: 3, 2: 4}


def test_incomplete_trajectories_assigned_by_subspace():
    X, truth = paper_scene(2)
    X = X.copy()
    X[:60, :10] = np.nan           # 10 features observed only in the last 40 frames
    X[:-1, 10] = np.nan            # one feature seen in a single frame
    seg = CosteiraKanadeSegmenter(n_objects=3).fit(X)
    assert seg.labels_[10] == -1
    assert not seg.complete_[:11].any() and seg.complete_[11:].all()
    mask = np.arange(118) != 10
    assert misclassification(seg.labels_[mask], truth[mask]) == 0.0


def test_per_feature_sigma_enters_the_noise_model():
    X, _ = paper_scene(4)
    low = CosteiraKanadeSegmenter().fit(X, sigma=np.full(118, 1.0))
    high = CosteiraKanadeSegmenter().fit(X, sigma=np.full(118, 200.0))
    assert low.rank_ >= 10
    assert high.rank_ == 2 and high.n_objects_ == 1
    with pytest.raises(ValueError, match='sigma must be'):
        CosteiraKanadeSegmenter().fit(X, sigma=np.ones(5))


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match='at least 2 frames'):
        CosteiraKanadeSegmenter().fit(np.zeros((1, 20, 2)))
    with pytest.raises(ValueError, match=r'\(F, N, 2\)'):
        CosteiraKanadeSegmenter().fit(np.zeros((5, 20)))


def test_rank_from_noise_model_eq_86():
    s = np.array([100.0, 50.0, 3.0, 2.0, 1.0])
    # tails of squares: r=2 -> 14, r=3 -> 5, r=4 -> 1
    assert rank_from_singular_values(s, noise=14.0) == 2
    assert rank_from_singular_values(s, noise=13.9) == 3
    assert rank_from_singular_values(s, noise=14.0, T=0.5) == 3
    assert rank_from_singular_values(s, noise=1e9, min_rank=2) == 2
    assert noise_energy(1.0, 10, 7) == 140.0
    assert noise_energy(np.array([1.0, 2.0]), 10) == 2 * 10 * (1 + 4)


def test_greedy_sort_and_energy_profile():
    rng = np.random.default_rng(0)
    blocks = [rng.normal(size=(n, r)) for n, r in ((12, 3), (9, 2))]
    V = np.zeros((21, 5))
    V[:12, :3] = np.linalg.qr(blocks[0])[0]
    V[12:, 3:] = np.linalg.qr(blocks[1])[0]
    perm = rng.permutation(21)
    Q2 = (V[perm] @ V[perm].T) ** 2
    order = greedy_sort(Q2)
    group = (perm[order] >= 12).astype(int)
    assert np.count_nonzero(np.diff(group)) == 1                   # two contiguous runs
    Qs = Q2[np.ix_(order, order)]
    eps = energy_profile(Qs)
    brute = [Qs[:m, :m].sum() for m in range(1, 22)]
    np.testing.assert_allclose(eps, brute)
    cols = rank_jump_columns(eps, 5)
    assert cols[0] == 0 and cols[-1] == 21 and np.all(np.diff(cols) > 0)
    bounds, ranks = detect_blocks(Qs, eps, 5)
    first = 12 if group[0] == 0 else 9
    assert list(bounds) == [0, first, 21] and sorted(ranks) == [2, 3]


def test_hopkins_sequence(hopkins_dir):
    d = scipy.io.loadmat(hopkins_dir / 'three-cars_g12_truth.mat')
    X = np.transpose(d['y'][:2] / d['y'][2:3], (2, 1, 0))
    s = d['s'].ravel()
    seg = CosteiraKanadeSegmenter(n_objects=2).fit(X)
    assert misclassification(seg.labels_, s) < 0.15   # measured 0.065


def test_features_that_come_and_go_are_completed_then_factorized():
    from ms_ros.core.missing import drop_runs
    X, truth = paper_scene(seed=4, F=40)
    # 10 % of observations lost in runs already leaves only 5 % of trajectories complete;
    # at 30 % the completed W is too rough for the greedy sort (about 30 % error, measured).
    X = drop_runs(X, 0.1, np.random.default_rng(1))
    assert np.isfinite(X).all(axis=(0, 2)).mean() < 0.5      # most trajectories have gaps
    seg = make_segmenter('factorization', n_objects=3).fit(X)
    assert (seg.labels_ >= 0).all()
    assert misclassification(seg.labels_, truth) < 0.1
