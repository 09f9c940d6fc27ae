"""EM refinement initialised by PDA (Vidal & Ma 2006, section 5.2 "PDA + EM")."""
import numpy as np

from ms_ros.core.metrics import misclassification
from ms_ros.core.pda_2d import Affine2D, Translational2D
from ms_ros.core.pda_3d import Translational3D
from ms_ros.core.pda_em import em_refine, refit_hard
from test_pda_scenes import scene_2d, scene_translational_3d


def test_em_repairs_a_perturbed_initialisation_and_converges():
    rng = np.random.default_rng(0)
    x1, x2, labels, _ = scene_2d('affine', 3, 150, 0.5, rng)
    model = Affine2D(x1, x2)
    wrong = labels.copy()
    flip = rng.choice(150, 30, replace=False)
    wrong[flip] = (wrong[flip] + 1) % 3
    params, _ = refit_hard(model, wrong, 3, rounds=1)
    em = em_refine(model, params, max_iter=100, tol=1e-6)
    assert em.converged and 1 <= em.n_iter < 100
    assert misclassification(em.labels, labels) <= 0.01
    np.testing.assert_allclose(em.responsibilities.sum(axis=1), 1)
    # Residual x2 - A x1 carries the noise of both views: about 0.5 * sqrt(2) px per coordinate.
    assert 0.6 < em.sigma < 0.85, em.sigma


def test_em_iteration_cap_and_zero_iterations():
    rng = np.random.default_rng(1)
    x1, x2, labels, _ = scene_2d('translational', 2, 60, 0.5, rng)
    model = Translational2D(x1, x2)
    params = model.initialise(2, 0.02)
    capped = em_refine(model, params, max_iter=1, tol=0.0)
    assert capped.n_iter == 1 and not capped.converged
    none = em_refine(model, params, max_iter=0)
    assert none.n_iter == 0 and np.array_equal(none.params[0], params[0])
    assert misclassification(none.labels, labels) == 0


def test_pda_plus_em_not_worse_than_pda_on_3d_translations():
    rng = np.random.default_rng(2)
    e_pda, e_em = [], []
    for _ in range(6):
        x1, x2, labels, _ = scene_translational_3d(2, 200, 1.0, rng)
        model = Translational3D(x1, x2)
        params = model.initialise(2, 0.02)
        e_pda.append(misclassification(em_refine(model, params, max_iter=0).labels, labels))
        e_em.append(misclassification(em_refine(model, params, max_iter=50).labels, labels))
    assert np.mean(e_em) <= np.mean(e_pda) + 0.005
    assert np.mean(e_em) <= 0.03


def test_fixed_sigma_is_used():
    rng = np.random.default_rng(3)
    x1, x2, labels, _ = scene_2d('translational', 2, 60, 0.2, rng)
    model = Translational2D(x1, x2)
    em = em_refine(model, model.initialise(2, 0.02), sigma=np.full(60, 2.0))
    assert abs(em.sigma - 2.0) < 1e-9
