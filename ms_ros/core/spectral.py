"""Normalised-cut spectral clustering on a powered shape-interaction affinity.

Shi & Malik's normalised cut relaxed to the top eigenvectors of D^-1/2 A D^-1/2, rows
normalised and clustered by k-means (Ng, Jordan & Weiss); the affinity is the robust shape
interaction matrix of Ji, Salzmann & Li (2015): rows of V normalised, max(V V^T, 0)^alpha.
"""
import numpy as np
import scipy.linalg
import scipy.sparse.linalg

# Below this size a dense eigh is as fast as Lanczos and never fails to converge.
_DENSE_EIG_MAX_N = 120


def normalize_rows(V):
    """Rows scaled to unit length (zero rows stay zero)."""
    norms = np.linalg.norm(V, axis=1, keepdims=True)
    return V / np.where(norms > 0, norms, 1.0)


def right_singular_vectors(W):
    """(s, Vt) of W = U diag(s) Vt, from the eigenvectors of the small Gram matrix when W is wide.

    W is 2F x N with 2F << N: the 2F x 2F eigenproblem is several times faster than the SVD,
    and the leading singular vectors, the only ones used, keep full accuracy.
    """
    m, n = W.shape
    if m * 2 > n:
        _, s, Vt = np.linalg.svd(W, full_matrices=False)
        return s, Vt
    w, U = np.linalg.eigh(W @ W.T)
    w, U = w[::-1], U[:, ::-1]
    s = np.sqrt(np.maximum(w, 0.0))
    keep = s > s[0] * 1e-7 if s[0] > 0 else np.zeros(m, dtype=bool)
    Vt = np.zeros((m, n))
    Vt[keep] = (U[:, keep].T @ W) / s[keep, None]
    return s, Vt


def powered_affinity(V, alpha=3.0, out=None, V_cols=None):
    """A = max(V_n V_n^T, 0)^alpha with V_n the row-normalised V (RSIM, Ji et al. 2015, eq. 6).

    out: an (N, N) buffer to fill (float64 or float32), reused across candidate ranks: a fresh
    N x N array per rank costs more in page faults than the arithmetic does. V_cols: the
    affinities of V's rows to these rows instead, (N, M) (Nystrom landmarks).
    """
    Vn = normalize_rows(np.asarray(V, dtype=float))
    Vc = Vn if V_cols is None else normalize_rows(np.asarray(V_cols, dtype=float))
    N, M = Vn.shape[0], Vc.shape[0]
    A = np.empty((N, M)) if out is None else out
    Vn = Vn.astype(A.dtype, copy=False)
    Vc = Vc.astype(A.dtype, copy=False)
    # Row blocks whose scratch stays in cache (about 1 MB), so each pass is cheap.
    step = max(1, min(N, (1 << 17) // max(M, 1)))
    scratch = np.empty((min(step, N), M), dtype=A.dtype)
    for i in range(0, N, step):
        B = A[i:i + step]
        np.dot(Vn[i:i + step], Vc.T, out=B)
        np.maximum(B, 0.0, out=B)
        if alpha == 3:
            # Two multiplies instead of pow: this runs once per candidate rank.
            T = scratch[:B.shape[0]]
            np.multiply(B, B, out=T)
            np.multiply(B, T, out=B)
        else:
            np.power(B, alpha, out=B)
    return A


def normalized_affinity(A):
    """(M, sqrt_d): M = D^-1/2 A D^-1/2 and sqrt of the degrees (Ng, Jordan & Weiss 2001)."""
    d = A.sum(axis=1)
    sqrt_d = np.sqrt(np.maximum(d, np.finfo(float).tiny))
    inv = 1.0 / sqrt_d
    return A * inv[:, None] * inv[None, :], sqrt_d


def top_eigenvectors(M, k, v0=None):
    """(eigenvalues descending (k,), eigenvectors (N, k)) of the symmetric M."""
    N = M.shape[0]
    k = min(k, N)
    if N > _DENSE_EIG_MAX_N and k < N // 4:
        try:
            w, U = scipy.sparse.linalg.eigsh(M, k=k, which='LA', v0=v0, tol=1e-5,
                                             ncv=min(N, max(2 * k + 1, 20)))
            order = np.argsort(w)[::-1]
            return w[order], U[:, order]
        except scipy.sparse.linalg.ArpackError:
            pass  # rare non-convergence: the dense solver below always answers
    w, U = scipy.linalg.eigh(M, subset_by_index=[N - k, N - 1])
    return w[::-1], U[:, ::-1]


def normalized_top_eigenvectors(A, k, v0=None):
    """(eigenvalues (k,), eigenvectors (N, k)) of M = D^-1/2 A D^-1/2 without forming M.

    Lanczos needs only products with M, diag(s) A diag(s) x, so A's buffer is used as it is
    (also in float32: half the memory traffic). D^1/2 1 is M's top eigenvector, eigenvalue 1
    (Ng, Jordan & Weiss 2001), so only the next k - 1 are computed, unless v0 is given (then
    ARPACK starts from it on M itself).
    """
    N = A.shape[0]
    k = min(k, N)
    d = A.sum(axis=1, dtype=float)
    sqrt_d = np.sqrt(np.maximum(d, np.finfo(float).tiny))
    inv = (1.0 / sqrt_d)[:, None]
    if N <= _DENSE_EIG_MAX_N or k >= N // 4:
        return top_eigenvectors(A * inv * inv.T, k)
    dtype = A.dtype

    def matmat(X):
        X = X.reshape(N, -1)
        return (A @ (X * inv).astype(dtype, copy=False)).astype(float, copy=False) * inv
    v1 = sqrt_d / np.linalg.norm(sqrt_d)
    try:
        if v0 is None:
            if k == 1:
                return np.ones(1), v1[:, None]
            # Deflated by the known top pair (1, v1): ARPACK looks for k - 1 vectors of
            # M - v1 v1^T, about 10 % fewer products than for k of M (and no restart from v1,
            # which, being invariant, ends a Krylov sequence at once).
            def deflated(X):
                Y = matmat(X)
                return Y - v1[:, None] * (v1 @ Y)[None, :]
            op = scipy.sparse.linalg.LinearOperator((N, N), matvec=deflated, matmat=deflated, dtype=float)
            x0 = np.random.default_rng(N).standard_normal(N)
            w, U = scipy.sparse.linalg.eigsh(op, k=k - 1, which='LA', tol=1e-5, v0=x0 - v1 * (v1 @ x0),
                                             ncv=min(N, max(2 * k - 1, 20)))
            order = np.argsort(w)[::-1]
            return np.concatenate([[1.0], w[order]]), np.column_stack([v1, U[:, order]])
        op = scipy.sparse.linalg.LinearOperator((N, N), matvec=matmat, matmat=matmat, dtype=float)
        w, U = scipy.sparse.linalg.eigsh(op, k=k, which='LA', tol=1e-5, ncv=min(N, max(2 * k + 1, 20)), v0=v0)
        order = np.argsort(w)[::-1]
        return w[order], U[:, order]
    except scipy.sparse.linalg.ArpackError:
        return top_eigenvectors(A * inv * inv.T, k)


def nystrom_embedding(V, landmarks, k, alpha=3.0, buffers=None):
    """(Y (N, k_max) unnormalised spectral embedding of all N rows, eigenvalues) from m landmarks.

    The normalised-cut eigenvectors are computed on the m x m affinity of the landmark rows
    of V only and extended to every row by the Nystrom formula (Fowlkes, Belongie, Chung &
    Malik, PAMI 2004, eq. 4; Bengio et al. 2004): y(x) = sum_j A(x, j) u_j / (sqrt(d_j) w),
    up to a per-row factor that the row normalisation before k-means removes. O(N m) instead
    of O(N^2). buffers: optional float32 (m, m) and (N, m) arrays reused between calls.
    """
    V = np.asarray(V, dtype=float)
    Vl = V[landmarks]
    m, N = len(landmarks), V.shape[0]
    if buffers is None:
        buffers = (np.empty((m, m), np.float32), np.empty((N, m), np.float32))
    A = powered_affinity(Vl, alpha, out=buffers[0])
    w, U = normalized_top_eigenvectors(A, k)
    d = A.sum(axis=1, dtype=float)
    inv = 1.0 / np.sqrt(np.maximum(d, np.finfo(float).tiny))
    C = powered_affinity(V, alpha, out=buffers[1], V_cols=Vl)
    # Eigenvalues near zero would blow their (useless) coordinates up: floor them.
    P = (U * inv[:, None]) / np.maximum(w, 1e-6)[None, :]
    return (C @ P.astype(C.dtype)).astype(float), w


def spectral_embedding(A, k):
    """(Y (N, k) row-normalised top-k eigenvectors of the normalised affinity, eigenvalues (k,))."""
    M, sqrt_d = normalized_affinity(A)
    # D^1/2 1 is the top eigenvector: starting Lanczos there is deterministic and fast.
    w, U = top_eigenvectors(M, k, v0=sqrt_d / np.linalg.norm(sqrt_d))
    return normalize_rows(U), w


def _kmeans_pp(Y, k, rng):
    """k-means++ seeding (Arthur & Vassilvitskii 2007): centres drawn by squared distance."""
    centres = np.empty((k, Y.shape[1]))
    centres[0] = Y[rng.integers(len(Y))]
    d2 = ((Y - centres[0]) ** 2).sum(axis=1)
    for j in range(1, k):
        total = d2.sum()
        # rng.choice(len(Y), p=d2 / total) without its argument checks: the same draw.
        i = int(np.searchsorted(np.cumsum(d2) / total, rng.random(), side='right')) if total > 0 \
            else rng.integers(len(Y))
        centres[j] = Y[i]
        d2 = np.minimum(d2, ((Y - centres[j]) ** 2).sum(axis=1))
    return centres


def _lloyd(Y, centres, n_iter):
    """Lloyd iterations from centres; (labels, cost) or None when a cluster empties."""
    k = len(centres)
    sq = (Y ** 2).sum(axis=1)
    labels = None
    for _ in range(n_iter):
        d2 = sq[:, None] - 2.0 * Y @ centres.T + (centres ** 2).sum(axis=1)[None, :]
        new = d2.argmin(axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        if (counts == 0).any():
            return None
        # Cluster sums as one product with the k x N indicator (np.add.at is an unbuffered loop).
        centres = (labels == np.arange(k)[:, None]).astype(Y.dtype) @ Y
        centres /= counts[:, None]
    cost = float(((Y - centres[labels]) ** 2).sum())
    return labels, cost


def kmeans(Y, k, rng, n_init=3, n_iter=50):
    """Labels (N,) of the best of n_init k-means++ runs (lowest within-cluster sum of squares)."""
    Y = np.asarray(Y, dtype=float)
    best_cost, best = np.inf, None
    if len(Y) >= k:
        for _ in range(n_init):
            out = _lloyd(Y, _kmeans_pp(Y, k, rng), n_iter)
            if out is not None and out[1] < best_cost:
                best, best_cost = out[0], out[1]
    if best is None:
        # Every start emptied a cluster (fewer distinct points than k): split by the first axis.
        best = np.minimum((np.argsort(np.argsort(Y[:, 0])) * k) // max(len(Y), 1), k - 1)
    return best.astype(np.int64)


def normalized_cut(A, labels):
    """Ncut = sum_k cut(A_k, rest) / vol(A_k) (Shi & Malik 2000, eq. 2 generalised to k groups)."""
    d = A.sum(axis=1)
    total = 0.0
    for j in np.unique(labels[labels >= 0]):
        m = labels == j
        vol = d[m].sum()
        if vol > 0:
            total += (vol - A[np.ix_(m, m)].sum()) / vol
    return float(total)


def spectral_clustering(A, k, rng=None, n_init=3):
    """Labels (N,) of the normalised-cut clustering of affinity A into k groups, and eigenvalues."""
    rng = np.random.default_rng(rng)
    Y, w = spectral_embedding(A, k)
    return kmeans(Y, k, rng, n_init=n_init), w
