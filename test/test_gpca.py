"""GPCA / PDA for hyperplanes in C^K (Vidal & Ma 2006, section 2, Algorithm 1)."""
from math import comb

import numpy as np
import pytest

from ms_ros.core import gpca


def _hyperplane_data(rng, normals, per=40, noise=0.0):
    Z, labels = [], []
    for i, b in enumerate(normals):
        X = rng.normal(size=(per, len(b))) + 1j * rng.normal(size=(per, len(b)))
        # Project onto b^T z = 0 (plain transpose, no conjugation): z - (b^T z) conj(b)/||b||^2.
        X = X - np.outer(X @ b, np.conj(b)) / np.vdot(b, b).real
        Z.append(X + noise * (rng.normal(size=X.shape) + 1j * rng.normal(size=X.shape)))
        labels += [i] * per
    return np.vstack(Z), np.array(labels)


def test_veronese_degree_lexicographic_order_and_dimension():
    E = gpca.veronese_exponents(2, 3)
    assert E.tolist() == [[2, 0, 0], [1, 1, 0], [1, 0, 1], [0, 2, 0], [0, 1, 1], [0, 0, 2]]
    for n, K in [(1, 2), (3, 2), (3, 4), (4, 3)]:
        assert gpca.veronese_exponents(n, K).shape == (comb(n + K - 1, n), K) == (gpca.n_monomials(n, K), K)
    z = np.array([[2.0, 3.0 + 1j, -1.0]])
    np.testing.assert_allclose(gpca.veronese(z, 2)[0], [4, 6 + 2j, -2, (3 + 1j) ** 2, -(3 + 1j), 1])


def test_gradient_matches_finite_differences_complex():
    rng = np.random.default_rng(0)
    n, K = 3, 3
    c = rng.normal(size=gpca.n_monomials(n, K)) + 1j * rng.normal(size=gpca.n_monomials(n, K))
    z = rng.normal(size=(4, K)) + 1j * rng.normal(size=(4, K))
    D = gpca.polynomial_gradient(z, c, n)
    h = 1e-6
    for k in range(K):
        e = np.zeros(K)
        e[k] = h
        num = (gpca.polynomial_values(z + e, c, n) - gpca.polynomial_values(z - e, c, n)) / (2 * h)
        np.testing.assert_allclose(D[:, k], num, rtol=1e-6, atol=1e-8)


def test_pda_recovers_complex_hyperplanes_exactly():
    rng = np.random.default_rng(1)
    B = rng.normal(size=(3, 4)) + 1j * rng.normal(size=(3, 4))
    Z, labels = _hyperplane_data(rng, B)
    res = gpca.pda(Z, kappa=1e-6)
    assert res.n == 3
    # Each true normal is matched by one estimated normal up to a complex scale.
    Bu = B / np.linalg.norm(B, axis=1, keepdims=True)
    G = np.abs(res.normals.conj() @ Bu.T)
    assert np.all(np.sort(G.max(axis=0)) > 1 - 1e-8)
    assert np.all(np.abs(np.linalg.norm(res.normals, axis=1) - 1) < 1e-12)
    truth = np.argmax(G, axis=0)
    np.testing.assert_array_equal(res.labels, truth[labels])


def test_pda_last_entry_normalisation_and_noise():
    rng = np.random.default_rng(2)
    B = rng.normal(size=(2, 3)) + 1j * rng.normal(size=(2, 3))
    B = B / B[:, -1:]
    Z, labels = _hyperplane_data(rng, B, per=100, noise=0.01)
    res = gpca.pda(Z, n=2, normalisation='last')
    np.testing.assert_allclose(res.normals[:, -1], 1)
    err = min(np.max(np.abs(res.normals - B)), np.max(np.abs(res.normals[::-1] - B)))
    assert err < 0.1
    agree = np.mean(res.labels == labels)
    assert max(agree, 1 - agree) > 0.95


def test_model_selection_eq8_counts_hyperplanes():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3):
        B = rng.normal(size=(n, 3))
        Z, _ = _hyperplane_data(rng, B.astype(complex), per=50, noise=1e-4)
        n_hat, scores = gpca.select_n(lambda i: gpca.embedded_data_matrix(Z, i), 1e-4, 5, len(Z))
        assert n_hat == n, scores


def test_pda_rejects_bad_input():
    with pytest.raises(ValueError, match='finite'):
        gpca.pda(np.array([[1.0, np.nan]]), n=1)
    with pytest.raises(ValueError, match='normalisation'):
        gpca.pda(np.ones((5, 2)), n=1, normalisation='bogus')
