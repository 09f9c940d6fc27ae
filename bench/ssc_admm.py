"""Textbook Sparse Subspace Clustering by ADMM (Elhamifar & Vidal, TPAMI 2013).

A BASELINE for the benchmarks only, not part of ms_ros: the field's standard
reference method, written here because no maintained PyPI package ships it.
Lasso version with the affine constraint (the paper's eq. for motion
segmentation), alpha = 800 as in their Hopkins155 experiments, then spectral
clustering of |C| + |C|^T.
"""
import numpy as np
from scipy.linalg import cho_factor, cho_solve


def ssc_coefficients(Y, alpha=800.0, max_iter=200, tol=2e-4):
    """Solve min ||C||_1 + lambda/2 ||Y - YC||^2, 1^T C = 1, diag(C) = 0 by ADMM."""
    Y = np.asarray(Y, dtype=float)
    N = Y.shape[1]
    G = Y.T @ Y
    # lambda from alpha as in the reference code: lambda = alpha / mu, mu = min_i max_{j!=i} |y_i^T y_j|
    off = np.abs(G - np.diag(np.diag(G)))
    mu_z = np.min(off.max(axis=0))
    lam = alpha / max(mu_z, 1e-12)
    rho = alpha
    A = lam * G + rho * np.eye(N) + rho * np.ones((N, N))
    factor = cho_factor(A)
    C = np.zeros((N, N))
    Lam = np.zeros((N, N))
    delta = np.zeros(N)
    ones = np.ones(N)
    for _ in range(max_iter):
        Z = cho_solve(factor, lam * G + rho * (C - Lam / rho) + rho * np.outer(ones, ones - delta / rho))
        C_new = np.sign(Z + Lam / rho) * np.maximum(np.abs(Z + Lam / rho) - 1.0 / rho, 0.0)
        np.fill_diagonal(C_new, 0.0)
        Lam = Lam + rho * (Z - C_new)
        delta = delta + rho * (ones @ Z - ones)
        err = max(np.abs(Z - C_new).max(), np.abs(ones @ Z - ones).max())
        C = C_new
        if err < tol:
            break
    return C


def spectral_labels(affinity, n_clusters, seed=0):
    """Normalised-cut spectral clustering (Ng-Jordan-Weiss) with scipy k-means."""
    from scipy.cluster.vq import kmeans2
    A = 0.5 * (affinity + affinity.T)
    d = A.sum(axis=1)
    d[d <= 0] = 1e-12
    Dm = 1.0 / np.sqrt(d)
    L = Dm[:, None] * A * Dm[None, :]
    w, U = np.linalg.eigh(L)
    U = U[:, -n_clusters:]
    U /= np.linalg.norm(U, axis=1, keepdims=True) + 1e-12
    best, best_cost = None, np.inf
    rng = np.random.default_rng(seed)
    for _ in range(10):
        cent, lab = kmeans2(U, n_clusters, minit='++', seed=rng)
        cost = ((U - cent[lab]) ** 2).sum()
        if cost < best_cost:
            best, best_cost = lab, cost
    return best


def ssc_segment(W, n_clusters, alpha=800.0):
    """Labels of the N columns of W (2F x N) by SSC-ADMM + spectral clustering."""
    C = ssc_coefficients(W, alpha=alpha)
    # normalise columns as the reference code does before building the graph
    Cn = np.abs(C) / (np.abs(C).max(axis=0, keepdims=True) + 1e-12)
    return spectral_labels(Cn + Cn.T, n_clusters)
