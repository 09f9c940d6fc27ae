"""Missing data: low-rank completion of the measurement matrix W.

Features that appear late or vanish early leave holes in W. W of n rigid bodies has rank
<= 4n (Costeira & Kanade 1998, section 3), so the holes are filled by iterative SVD
imputation ("hard impute", Mazumder, Hastie & Tibshirani 2010, section 7): fill, project on
the best rank-r approximation, put back the observed entries, repeat.
"""
import numpy as np


def initial_fill(W, observed):
    """W with holes filled per row by the observed row mean plus the trajectory's mean offset."""
    W = np.array(W, dtype=float)
    obs = observed.astype(float)
    counts = obs.sum(axis=1, keepdims=True)
    Wz = np.where(observed, W, 0.0)
    row_mean = Wz.sum(axis=1, keepdims=True) / np.maximum(counts, 1)
    # Offset of each trajectory from the row means over its observed frames, taken per
    # coordinate (u rows, v rows): a feature that vanishes keeps moving with the scene.
    F = W.shape[0] // 2
    filled = np.empty_like(W)
    for rows in (slice(0, F), slice(F, 2 * F)):
        dev = np.where(observed[rows], W[rows] - row_mean[rows], 0.0)
        n = np.maximum(obs[rows].sum(axis=0), 1)
        offset = dev.sum(axis=0) / n
        filled[rows] = np.where(observed[rows], W[rows], row_mean[rows] + offset[None, :])
    return filled


def outer_rows(M):
    """(m, r*r): row i is the flattened outer product M[i] M[i]^T.

    With it, sum_i o_i M[i] M[i]^T for many masks o is one matrix product O^T outer_rows(M).
    """
    return (M[:, :, None] * M[:, None, :]).reshape(M.shape[0], -1)


def _ridge_solve(G, b, ridge):
    """Batched (G + ridge tr(G)/r I) x = b for G (B, r, r), b (B, r)."""
    r = G.shape[-1]
    scale = np.trace(G, axis1=1, axis2=2)[:, None, None] / r
    G = G + (ridge * np.maximum(scale, 1e-12)) * np.eye(r)
    return np.linalg.solve(G, b[..., None])[..., 0]


def complete_low_rank(W, observed, rank, n_iter=50, tol=1e-5, W0=None, ridge=1e-6):
    """W with unobserved entries replaced by a rank-`rank` fit M S to the observed ones.

    Alternating least squares on the observed entries only (Buchanan & Fitzgibbon 2005,
    "damped Newton" baseline; Hartley & Schaffalitzky 2003 for affine factorization with missing
    data), every column's and every row's small normal equations solved in one batch; a tiny
    ridge keeps columns with fewer observed rows than `rank` determined. W0 is an optional warm
    start (e.g. the previous window's completion); `tol` is on the relative change of the fit.
    """
    observed = np.asarray(observed, dtype=bool)
    W = np.asarray(W, dtype=float)
    if observed.all():
        return W.copy()
    Z = initial_fill(W, observed) if W0 is None else np.where(observed, W, W0)
    rank = max(1, min(rank, min(Z.shape) - 1))
    U, s, _ = np.linalg.svd(Z, full_matrices=False)
    M = U[:, :rank] * s[:rank]
    O = observed.astype(float)
    Wo = np.where(observed, W, 0.0)
    prev = None
    for _ in range(n_iter):
        # Columns: (M^T O_p M) s_p = M^T O_p w_p for every trajectory p at once.
        G = (O.T @ outer_rows(M)).reshape(-1, rank, rank)
        S = _ridge_solve(G, Wo.T @ M, ridge).T
        # Rows: (S O_f S^T) m_f = S O_f w_f for every row f of W at once.
        G = (O @ outer_rows(S.T)).reshape(-1, rank, rank)
        M = _ridge_solve(G, Wo @ S.T, ridge)
        L = M @ S
        cost = float(np.sum((L - Wo)[observed] ** 2))
        if prev is not None and prev - cost <= tol * prev:
            break
        prev = cost
    return np.where(observed, W, L)


def drop_runs(X, fraction, rng=None):
    """Copy of X (F, N, 2) with about `fraction` of observations NaN in contiguous runs.

    Each feature appears late or vanishes early (equally likely): a run at the start or end of
    uniformly random length in [0, 2 fraction F], so the mean missing fraction is `fraction`.
    The benchmark's missing-data protocol; also used by tests.
    """
    rng = np.random.default_rng(rng)
    X = np.array(X, dtype=float)
    F, N = X.shape[:2]
    lengths = np.minimum(np.rint(rng.uniform(0, 2 * fraction * F, N)).astype(int), F - 2)
    at_start = rng.random(N) < 0.5
    f = np.arange(F)[:, None]
    drop = np.where(at_start[None, :], f < lengths[None, :], f >= F - lengths[None, :])
    X[drop] = np.nan
    return X
