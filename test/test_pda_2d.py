"""2-D translational, similarity and affine segmentation (Vidal & Ma 2006, section 3)."""
import numpy as np
import pytest

from ms_ros.core.metrics import misclassification
from ms_ros.core.pda_segmenters import PDAAffine2D, PDASimilarity2D, PDATranslational2D
from ms_ros.core.registry import make_segmenter
from test_pda_scenes import frames, scene_2d

CASES = [('translational', PDATranslational2D, 0.02),
         ('similarity', PDASimilarity2D, 0.03),
         ('affine', PDAAffine2D, 0.03)]


@pytest.mark.parametrize('kind,cls,max_err', CASES)
@pytest.mark.parametrize('n', [2, 3])
def test_two_view_misclassification_at_half_pixel(kind, cls, max_err, n):
    rng = np.random.default_rng(10 + n)
    errs = []
    for _ in range(4):
        x1, x2, labels, _ = scene_2d(kind, n, 150, 0.5, rng)
        est = cls(n_objects=n).fit(frames(x1, x2))
        errs.append(misclassification(est.labels_, labels))
    assert np.mean(errs) <= max_err, errs


@pytest.mark.parametrize('kind,cls,max_err', CASES)
def test_number_of_motions_estimated(kind, cls, max_err):
    rng = np.random.default_rng(20)
    for n in (2, 3):
        x1, x2, labels, _ = scene_2d(kind, n, 150, 0.5, rng)
        est = cls().fit(frames(x1, x2))
        assert est.n_objects_ == n
        assert misclassification(est.labels_, labels) <= 0.05


def test_translational_feature_points_near_perfect():
    rng = np.random.default_rng(3)
    for n in (2, 3):
        for _ in range(3):
            x1, x2, labels, _ = scene_2d('translational', n, 120, 0.5, rng)
            est = PDATranslational2D(n_objects=n).fit(frames(x1, x2))
            assert misclassification(est.labels_, labels) <= 0.01


def _match(models, truth, key):
    """Best error of the estimated parameters under the label permutation (brute force, n <= 3)."""
    import itertools
    return min(max(np.max(np.abs(key(models[p]) - t)) for p, t in zip(perm, truth))
               for perm in itertools.permutations(range(len(truth))))


def test_noise_free_parameters_recovered_in_pixels():
    rng = np.random.default_rng(4)
    x1, x2, labels, P = scene_2d('translational', 3, 60, 0.0, rng)
    est = PDATranslational2D(n_objects=3, em_iterations=0).fit(frames(x1, x2))
    assert _match(est.models_, [p[:, 2] for p in P], lambda m: m['T']) < 1e-8

    x1, x2, labels, P = scene_2d('similarity', 2, 60, 0.0, rng)
    est = PDASimilarity2D(n_objects=2).fit(frames(x1, x2))
    assert _match(est.models_, [p for p in P],
                  lambda m: np.column_stack([m['lambda'] * m['R'], m['T']])) < 1e-6

    x1, x2, labels, P = scene_2d('affine', 3, 90, 0.0, rng)
    est = PDAAffine2D(n_objects=3).fit(frames(x1, x2))
    assert _match(est.models_, P, lambda m: m['A']) < 1e-6
    assert misclassification(est.labels_, labels) == 0


def test_flow_variant_reports_flow_model():
    rng = np.random.default_rng(5)
    x1, x2, labels, P = scene_2d('affine', 2, 80, 0.0, rng)
    est = PDAAffine2D(n_objects=2, flow=True).fit(frames(x1, x2))
    assert misclassification(est.labels_, labels) == 0
    # u = x2 - x1 = (A - [I 0]) [x; 1]
    flowA = [p - np.column_stack([np.eye(2), np.zeros(2)]) for p in P]
    assert _match(est.models_, flowA, lambda m: m['A']) < 1e-6


def test_registry_names_and_sklearn_api():
    est = make_segmenter('pda-translational', n_objects=2, kappa=1e-3, delta=0.05)
    assert isinstance(est, PDATranslational2D) and est.kappa == 1e-3 and est.delta == 0.05
    rng = np.random.default_rng(6)
    x1, x2, labels, _ = scene_2d('translational', 2, 40, 0.1, rng)
    out = est.fit_predict(frames(x1, x2))
    assert out is est.labels_ and out.shape == (40,) and est.n_objects_ == 2
    assert len(est.models_) == 2 and est.responsibilities_.shape == (40, 2)
    with pytest.raises(ValueError, match='at least 2 frames'):
        est.fit(x1[None])
    with pytest.raises(ValueError, match=r'shape \(F, N, 2\)'):
        est.fit(x1)
    with pytest.raises(ValueError, match='infinite'):
        est.fit(np.full((2, 4, 2), np.inf))


def test_similarity_flow_and_known_sigma():
    rng = np.random.default_rng(7)
    x1, x2, labels, P = scene_2d('similarity', 2, 100, 0.3, rng)
    X = frames(x1, x2)
    flow = PDASimilarity2D(n_objects=2, flow=True).fit(X)
    assert misclassification(flow.labels_, labels) <= 0.02
    # u = x2 - x1 = (lambda R - I) x + T: the flow model's lambda R is the points' minus I.
    flowP = [np.column_stack([p[:, :2] - np.eye(2), p[:, 2] / 100]) for p in P]
    err = _match(flow.models_, flowP, lambda m: np.column_stack([m['lambda'] * m['R'], m['T'] / 100]))
    assert err < 0.01
    fixed = PDASimilarity2D(n_objects=2).fit(X, sigma=np.full(100, 0.3))
    assert misclassification(fixed.labels_, labels) <= 0.02
    assert fixed.em_iterations_[0] >= 1


def test_too_few_features_is_a_clear_error():
    rng = np.random.default_rng(8)
    x1, x2, _, _ = scene_2d('affine', 2, 12, 0.0, rng)
    X = frames(x1, x2)
    X[1, :6] = np.nan
    with pytest.raises(ValueError, match='observes the 20 features'):
        PDAAffine2D(n_objects=3).fit(X)
    with pytest.raises(ValueError, match='n_objects must be >= 1'):
        PDAAffine2D(n_objects=0).fit(X)
