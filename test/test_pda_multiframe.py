"""Combining pairwise segmentations over frames with Bayes' rule (Vidal & Ma 2006, note 9)."""
import numpy as np
import scipy.io as sio

from ms_ros.core.metrics import misclassification
from ms_ros.core.pda_multiframe import align_labels, combine_pairwise
from ms_ros.core.pda_segmenters import PDAAffine2D, PDATranslational2D


def test_align_labels_undoes_a_permutation():
    rng = np.random.default_rng(0)
    P = rng.dirichlet(np.ones(3) * 0.3, size=50)
    perm = np.array([2, 0, 1])
    Q = P[:, perm]
    assert np.array_equal(Q[:, align_labels(P, Q)], P)


def test_combine_pairwise_consistent_labels_and_bayes_vote():
    truth = np.repeat([0, 1, 2], 20)
    onehot = np.eye(3)[truth]
    pairs = []
    rng = np.random.default_rng(1)
    for f in range(5):
        P = 0.9 * onehot + 0.1 / 3
        if f == 2:
            P[:5] = np.eye(3)[(truth[:5] + 1) % 3] * 0.9 + 0.1 / 3  # one pair wrong on 5 points
        pairs.append((np.arange(60), P[:, rng.permutation(3)]))
    # A sixth pair sees only the first 10 features.
    pairs.append((np.arange(10), (0.9 * onehot + 0.1 / 3)[:10, ::-1]))
    labels, post, perms = combine_pairwise(pairs, 62, 3)
    assert misclassification(labels[:60], truth) == 0
    assert np.all(labels[60:] == -1) and np.all(np.isnan(post[60:]))
    np.testing.assert_allclose(post[:60].sum(axis=1), 1)


def test_multiframe_with_missing_features_and_label_switching():
    rng = np.random.default_rng(2)
    F, N = 6, 90
    truth = np.repeat([0, 1, 2], 30)
    X = np.zeros((F, N, 2))
    X[0] = rng.uniform(0, 500, (N, 2))
    for f in range(1, F):
        T = rng.uniform(-15, 15, (3, 2))
        while min(np.linalg.norm(T[i] - T[k]) for i in range(3) for k in range(i)) < 8:
            T = rng.uniform(-15, 15, (3, 2))
        X[f] = X[f - 1] + T[truth]
    X += rng.normal(0, 0.5, X.shape)
    X[3:, :5] = np.nan          # features lost after frame 2
    X[:, 89] = np.nan           # never observed
    X[0, 88] = np.nan           # observed in isolated frames only: no pair
    X[2:, 88] = np.nan
    est = PDATranslational2D(n_objects=3).fit(X)
    assert est.labels_[89] == -1
    assert misclassification(est.labels_[:88], truth[:88]) == 0
    assert len(est.pair_labels_) == F - 1 and len(est.pair_models_) == F - 1
    # Pairwise labels are expressed in the combined labelling.
    for pl in est.pair_labels_:
        seen = pl >= 0
        assert np.mean(pl[seen] == est.labels_[seen]) > 0.95


def test_affine_flow_over_frames():
    rng = np.random.default_rng(3)
    F, N = 4, 80
    truth = np.repeat([0, 1], 40)
    X = np.zeros((F, N, 2))
    X[0] = rng.uniform(0, 500, (N, 2))
    for f in range(1, F):
        for k in range(2):
            A = np.eye(2) + rng.uniform(-0.05, 0.05, (2, 2))
            m = truth == k
            X[f, m] = X[f - 1, m] @ A.T + rng.uniform(-20, 20, 2)
    est = PDAAffine2D(n_objects=2, flow=True).fit(X + rng.normal(0, 0.3, X.shape))
    assert misclassification(est.labels_, truth) <= 0.02


def test_kanatani_sequence_B_table2(hopkins_dir):
    # Table 2, sequence B: PDA 2-D translational combined over all frames is 100 % correct.
    d = sio.loadmat(hopkins_dir / 'kanatani2_truth.mat')
    X = np.transpose(d['y'][:2], (2, 1, 0))
    truth = d['s'].ravel()
    est = PDATranslational2D(n_objects=len(np.unique(truth))).fit(X)
    assert misclassification(est.labels_, truth) == 0
    pairs = [1 - misclassification(pl, truth) for pl in est.pair_labels_]
    assert np.mean(pairs) >= 0.99  # paper: 99.8 % mean over consecutive pairs


def test_every_registered_pda_method_runs_on_many_frames_with_gaps():
    from ms_ros.core.registry import METHODS, make_segmenter
    from test_pda_scenes import scene_rigid
    rng = np.random.default_rng(9)
    x1, x2, truth, _ = scene_rigid(2, 160, 0.3, rng)
    # Three frames: frame 2 continues each point's displacement (2-D motion, not a rigid one).
    X = np.stack([x1, x2, x2 + (x2 - x1)])
    X[2, :10] = np.nan
    for name in (m for m in METHODS if m.startswith('pda-')):
        est = make_segmenter(name, n_objects=2).fit(X)
        assert est.labels_.shape == (160,) and set(np.unique(est.labels_)) <= {0, 1}
        assert len(est.models_) == 2 and est.frame_pairs_ == [(0, 1), (1, 2)]
        if name in ('pda-fundamental', 'pda-3d-translational'):
            continue
        # Every model still separates two rigid motions seen from close by.
        assert misclassification(est.labels_, truth) < 0.3, name
