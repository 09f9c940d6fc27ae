"""GPCA for hyperplanes in C^K: the Polynomial Differentiation Algorithm.

Vidal & Ma 2006, section 2 and Algorithm 1. Vectors are complex (or real) and
transposed *without* conjugation (note 2), so b^T z is a plain bilinear product.
"""
import itertools
from dataclasses import dataclass
from functools import lru_cache
from math import comb

import numpy as np


def n_monomials(n, K):
    """M_n(K) = binom(n+K-1, n), the dimension of the degree-n homogeneous polynomials (section 2)."""
    return comb(n + K - 1, n)


@lru_cache(maxsize=None)
def veronese_exponents(n, K):
    """(M_n(K), K) int exponents of the monomials z^I in degree-lexicographic order (section 2).

    For K=3, n=2 the order is z1^2, z1 z2, z1 z3, z2^2, z2 z3, z3^2.
    """
    rows = []
    for combo in itertools.combinations_with_replacement(range(K), n):
        rows.append(np.bincount(np.asarray(combo, dtype=int), minlength=K))
    out = np.array(rows, dtype=int).reshape(-1, K)
    out.setflags(write=False)
    return out


def _powers(Z, n):
    """(N, K, n+1) table z_k^e, e = 0..n."""
    P = np.empty(Z.shape + (n + 1,), dtype=Z.dtype)
    P[..., 0] = 1
    for e in range(1, n + 1):
        P[..., e] = P[..., e - 1] * Z
    return P


def veronese(Z, n):
    """Veronese map v_n applied to every row of Z (N, K) -> (N, M_n(K)) (section 2, eq. 3)."""
    Z = np.atleast_2d(np.asarray(Z))
    K = Z.shape[1]
    E = veronese_exponents(n, K)
    P = _powers(Z, n)
    out = np.ones((Z.shape[0], E.shape[0]), dtype=Z.dtype)
    for k in range(K):
        out = out * P[:, k, E[:, k]]
    return out


def veronese_jacobian(Z, n):
    """d v_n(z) / dz for every row of Z: (N, M_n(K), K), used for Dp_n = J^T c (eq. 9)."""
    Z = np.atleast_2d(np.asarray(Z))
    N, K = Z.shape
    E = veronese_exponents(n, K)
    P = _powers(Z, n)
    J = np.zeros((N, E.shape[0], K), dtype=Z.dtype)
    for k in range(K):
        term = np.ones((N, E.shape[0]), dtype=Z.dtype) * E[:, k]
        for kk in range(K):
            ex = E[:, kk] - (1 if kk == k else 0)
            term = term * P[:, kk, np.clip(ex, 0, None)]
        J[:, :, k] = term
    return J


def embedded_data_matrix(Z, n):
    """L_n = [v_n(z^1), ..., v_n(z^N)]^T (eq. 6)."""
    return veronese(Z, n)


def polynomial_values(Z, c, n):
    """p_n(z) = c^T v_n(z) for every row of Z (eq. 3)."""
    return veronese(Z, n) @ c


def polynomial_gradient(Z, c, n):
    """Dp_n(z) for every row of Z: (N, K) (eq. 9)."""
    return np.einsum('nmk,m->nk', veronese_jacobian(Z, n), c)


def _reduce(L):
    """R of L = QR when L is tall: same singular values and right singular vectors, much cheaper SVD."""
    if L.shape[0] > 2 * L.shape[1]:
        return np.linalg.qr(L, mode='r')
    return L


def null_vector(L):
    """Least-squares solution of L c = 0, ||c|| = 1: the right singular vector of the smallest singular value (section 2.2)."""
    if L.shape[0] < L.shape[1]:
        # Underdetermined: every vector of the null space is a solution; take one of them.
        _, _, Vh = np.linalg.svd(L, full_matrices=True)
    else:
        _, _, Vh = np.linalg.svd(_reduce(L), full_matrices=False)
    # Without conjugation the coefficients are the conjugate of the row of Vh.
    return np.conj(Vh[-1])


def model_selection_score(L):
    """sigma_M^2(L) / sum_{k<M} sigma_k^2(L), the fitting term of eqs. 8, 32 and 39."""
    M = L.shape[1]
    s = np.linalg.svd(_reduce(L), compute_uv=False)
    if s.size < M:
        return 0.0
    head = float(np.sum(s[:M - 1] ** 2))
    return float(s[M - 1] ** 2) / head if head > 0 else 0.0


def select_n(embed, kappa, n_max, n_rows):
    """argmin_i { sigma_M^2(L_i) / sum_{k<M} sigma_k^2(L_i) + kappa M_i } (eq. 8; eqs. 32, 39 with embed).

    embed(i) returns L_i; only degrees with at least as many rows as columns are scored.
    """
    best, best_score, scores = 1, np.inf, {}
    for i in range(1, n_max + 1):
        L = embed(i)
        M = L.shape[1]
        if M > n_rows:
            break
        score = model_selection_score(L) + kappa * M
        scores[i] = score
        if score < best_score:
            best, best_score = i, score
    return best, scores


@dataclass
class PDAResult:
    """Output of Algorithm 1: n, coefficients c, normals b_i (rows), point labels and residuals."""
    n: int
    c: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    residuals: np.ndarray
    support: np.ndarray
    scores: dict


def _projector(K, normalisation):
    """Pi of Lemma 2: [I_{K-1} 0] when e_K^T b_i = 1, I_K when ||b_i|| = 1."""
    if normalisation == 'norm':
        return np.eye(K)
    if normalisation == 'last':
        return np.eye(K)[:K - 1]
    raise ValueError(f"normalisation must be 'norm' or 'last', got {normalisation!r}")


def hyperplane_residuals(Z, normals, normalisation='norm'):
    """|b_i^T z| / ||Pi b_i|| for every point and normal: (N, n) (denominator of eq. 13)."""
    Pi = _projector(Z.shape[1], normalisation)
    num = np.abs(Z @ normals.T)
    den = np.linalg.norm(normals @ Pi.T, axis=1)
    return num / np.maximum(den, 1e-300)


def pda_normals(Z, c, n, delta=0.02, normalisation='norm'):
    """Normals b_i from Dp_n at points y_i chosen by eqs. 12-13 (Algorithm 1 loop).

    Returns (normals (n, K), indices of the chosen y_i).
    """
    Z = np.atleast_2d(Z)
    K = Z.shape[1]
    Pi = _projector(K, normalisation)
    p = polynomial_values(Z, c, n)
    D = polynomial_gradient(Z, c, n)
    # Sampson distance of eq. 11 (up to the factor n).
    dist = np.abs(p) / np.maximum(np.linalg.norm(D @ Pi.T, axis=1), 1e-300)
    penalty = np.ones(Z.shape[0])
    normals, support = [], []
    for _ in range(n):
        # eq. 13: points near hyperplanes already found are penalised by dividing by their distance.
        objective = (dist + delta) / (penalty + delta)
        j = int(np.argmin(objective))
        g = D[j]
        if normalisation == 'norm':
            b = g / np.linalg.norm(g)
        else:
            b = g / g[-1] if abs(g[-1]) > 1e-300 else g
        normals.append(b)
        support.append(j)
        penalty = penalty * (np.abs(Z @ b) / np.linalg.norm(Pi @ b))
    return np.array(normals), np.array(support)


def pda(Z, n=None, kappa=1e-6, delta=0.02, normalisation='norm', n_max=6):
    """Algorithm 1 (PDA): cluster points Z (N, K) lying on hyperplanes of C^K.

    n=None estimates the number of hyperplanes with eq. 8 (weight kappa); delta is the
    constant of eq. 13; normalisation 'last' (e_K^T b = 1, Pi = [I 0]) or 'norm' (||b|| = 1, Pi = I).
    Points are labelled by their nearest hyperplane.
    """
    Z = np.atleast_2d(np.asarray(Z))
    if not np.all(np.isfinite(Z)):
        raise ValueError('PDA data must be finite')
    N, K = Z.shape
    scores = {}
    if n is None:
        n, scores = select_n(lambda i: embedded_data_matrix(Z, i), kappa, n_max, N)
    c = null_vector(embedded_data_matrix(Z, n))
    normals, support = pda_normals(Z, c, n, delta, normalisation)
    R = hyperplane_residuals(Z, normals, normalisation)
    labels = np.argmin(R, axis=1)
    return PDAResult(n=n, c=c, normals=normals, labels=labels, residuals=R, support=support, scores=scores)
