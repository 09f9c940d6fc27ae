"""3-D translational, rigid (multibody F) and homography segmentation (Vidal & Ma 2006, section 4)."""
import numpy as np
import pytest

from ms_ros.core.metrics import best_label_mapping, misclassification
from ms_ros.core.pda_segmenters import PDAFundamental, PDAHomography, PDATranslational3D
from test_pda_scenes import K_CAM, frames, scene_planes, scene_rigid, scene_translational_3d


def epipole_error_deg(est, labels, T):
    """Mean angle between estimated (calibrated) and true translations under the best label matching."""
    mapping = best_label_mapping(est.labels_, labels)
    errs = []
    for k, i in mapping.items():
        t = np.linalg.solve(K_CAM, est.models_[k]['epipole'])
        c = abs(t @ T[i]) / np.linalg.norm(t)
        errs.append(np.degrees(np.arccos(min(c, 1.0))))
    return float(np.mean(errs))


def test_paper_experiment_3d_translations_two_objects():
    # Section 5.2: two objects, noise 0 to 1 px, 500 x 500 images (few trials here; many in bench/).
    rng = np.random.default_rng(0)
    correct, angle = [], []
    for noise in (0.0, 0.25, 0.5, 0.75, 1.0):
        for _ in range(8):
            x1, x2, labels, T = scene_translational_3d(2, 200, noise, rng)
            est = PDATranslational3D(n_objects=2).fit(frames(x1, x2))
            correct.append(1 - misclassification(est.labels_, labels))
            angle.append(epipole_error_deg(est, labels, T))
    assert np.mean(correct) >= 0.96, correct
    assert np.mean(angle) <= 1.3, angle


def test_3d_translational_noise_free_exact_and_flow():
    rng = np.random.default_rng(1)
    x1, x2, labels, T = scene_translational_3d(3, 150, 0.0, rng)
    for flow in (False, True):
        est = PDATranslational3D(n_objects=3, flow=flow).fit(frames(x1, x2))
        assert misclassification(est.labels_, labels) == 0
        if not flow:
            assert epipole_error_deg(est, labels, T) < 1e-6


@pytest.mark.parametrize('n', [2, 3])
def test_3d_translational_misclassification(n):
    rng = np.random.default_rng(2 + n)
    errs = [misclassification(PDATranslational3D(n_objects=n).fit(frames(x1, x2)).labels_, lab)
            for x1, x2, lab, _ in (scene_translational_3d(n, 200, 0.5, rng) for _ in range(4))]
    assert np.mean(errs) <= 0.04, errs


@pytest.mark.parametrize('n', [2, 3])
def test_fundamental_misclassification(n):
    rng = np.random.default_rng(30 + n)
    errs = []
    for _ in range(5):
        x1, x2, labels, _ = scene_rigid(n, 300, 0.5, rng)
        errs.append(misclassification(PDAFundamental(n_objects=n).fit(frames(x1, x2)).labels_, labels))
    assert np.mean(errs) <= 0.10, errs


def test_fundamental_noise_free_recovers_matrices():
    rng = np.random.default_rng(5)
    x1, x2, labels, Fs = scene_rigid(2, 120, 0.0, rng)
    est = PDAFundamental(n_objects=2).fit(frames(x1, x2))
    assert misclassification(est.labels_, labels) == 0
    for k, i in best_label_mapping(est.labels_, labels).items():
        F, Ft = est.models_[k]['F'], Fs[i] / np.linalg.norm(Fs[i])
        assert min(np.linalg.norm(F - Ft), np.linalg.norm(F + Ft)) < 1e-6
        np.testing.assert_allclose(est.models_[k]['epipole'] @ F, 0, atol=1e-9)


@pytest.mark.parametrize('n', [2, 3])
def test_homography_misclassification(n):
    rng = np.random.default_rng(40 + n)
    errs = []
    for _ in range(5):
        x1, x2, labels, _ = scene_planes(n, 240, 0.5, rng)
        errs.append(misclassification(PDAHomography(n_objects=n).fit(frames(x1, x2)).labels_, labels))
    assert np.mean(errs) <= 0.10, errs
    assert 1 - np.mean(errs) >= 0.90


def test_homography_noise_free_recovers_matrices():
    rng = np.random.default_rng(6)
    x1, x2, labels, Hs = scene_planes(3, 150, 0.0, rng)
    est = PDAHomography(n_objects=3).fit(frames(x1, x2))
    assert misclassification(est.labels_, labels) == 0
    for k, i in best_label_mapping(est.labels_, labels).items():
        np.testing.assert_allclose(est.models_[k]['H'], Hs[i], atol=1e-6)


def test_homography_example1_needs_other_complexifications():
    # Example 1: one fronto-parallel plane normal, pure translations -> all e^{1,2} coincide.
    rng = np.random.default_rng(7)
    x1, x2, labels, _ = scene_planes(3, 150, 0.0, rng, degenerate=True)
    only12 = PDAHomography(n_objects=3, complexification=(0, 1), em_iterations=0).fit(frames(x1, x2))
    assert misclassification(only12.labels_, labels) > 0.2
    both = PDAHomography(n_objects=3).fit(frames(x1, x2))
    assert misclassification(both.labels_, labels) == 0


def test_model_selection_eqs_32_and_39():
    rng = np.random.default_rng(8)
    x1, x2, labels, _ = scene_rigid(2, 200, 0.5, rng)
    assert PDAFundamental().fit(frames(x1, x2)).n_objects_ == 2
    x1, x2, labels, _ = scene_planes(3, 200, 0.5, rng)
    assert PDAHomography().fit(frames(x1, x2)).n_objects_ == 3
    x1, x2, labels, _ = scene_translational_3d(3, 200, 0.5, rng)
    assert PDATranslational3D().fit(frames(x1, x2)).n_objects_ == 3
