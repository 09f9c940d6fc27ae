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
# Above this many bytes per matrix the block Lanczos multiplies one vector at a time.
_GEMM_MAX_BYTES = 2 << 20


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


def _orthonormal_rows(X, Q, rng):
    """(rows of X (R, b, N) made orthonormal and orthogonal to the rows of Q (R, m, N), T (R, b, b)).

    X has been orthogonalised against Q once already (classical Gram-Schmidt); this is the
    second pass that makes it orthogonal to working precision ("twice is enough"), then a QR,
    X_before = T^T X_after. Exhausted rows (T's diagonal ~ 0) are renewed at random.
    """
    X -= (X @ Q.transpose(0, 2, 1)) @ Q
    if X.shape[1] == 1:
        T = np.sqrt(np.einsum('rbn,rbn->rb', X, X))[:, :, None]
        X /= np.maximum(T, np.finfo(X.dtype).tiny)
        diag = T[:, :, 0]
    else:
        Qx, T = np.linalg.qr(X.transpose(0, 2, 1))
        X = Qx.transpose(0, 2, 1)
        diag = np.abs(np.diagonal(T, axis1=1, axis2=2))
    for i, j in zip(*np.nonzero(diag < 1e-6)):
        # The Krylov space of this item is invariant (e.g. exactly separated blocks): a new random
        # direction lets the search go on (as ARPACK restarts), so repeated eigenvalues are found.
        z = rng.standard_normal((1, 1, X.shape[2])).astype(X.dtype)
        others = np.concatenate([Q[i:i + 1], np.delete(X[i:i + 1], j, axis=1)], axis=1)
        for _ in range(2):
            z -= (z @ others.transpose(0, 2, 1)) @ others
        X[i, j] = z[0, 0] / np.linalg.norm(z)
        T[i, j, :] = 0.0
    return X, T


def batched_normalized_top_eigenvectors(A, k, tol=1e-5, max_dim=160):
    """(eigenvalues (R, k) descending, eigenvectors (R, N, k)) of every M_i = D_i^-1/2 A_i D_i^-1/2.

    A is a stack (R, N, N) of affinities, one per candidate rank. M's top eigenpair is known,
    (1, D^1/2 1) (Ng, Jordan & Weiss 2001); the next k - 1 come from block Lanczos with full
    reorthogonalisation (Golub & Van Loan, 4th ed., 10.3.6), block size k - 1, run on all R
    matrices at once: each step is one batched product with the stack, so the call overhead
    that dominates ARPACK's reverse communication at these sizes is paid once per step, not
    once per matrix and step. The Krylov vectors are kept in A's precision (float32: the
    tolerance is far above its rounding). A Ritz pair is accepted when its residual
    ||M u - theta u||, read off the Lanczos relation, is <= tol |theta| (ARPACK's criterion);
    items that do not converge within max_dim Krylov vectors fall back to
    normalized_top_eigenvectors.
    """
    A = np.asarray(A)
    R, N, _ = A.shape
    k = min(k, N)
    # Degrees as one matrix-vector product per item: several times faster than a float64
    # accumulating sum over a float32 stack, and as accurate as float32 A itself.
    d = (A @ np.ones(N, dtype=A.dtype)).astype(float)
    sqrt_d = np.sqrt(np.maximum(d, np.finfo(float).tiny))
    v1 = sqrt_d / np.linalg.norm(sqrt_d, axis=1, keepdims=True)
    w_out = np.ones((R, k))
    U_out = np.empty((R, N, k))
    U_out[:, :, 0] = v1
    if k == 1:
        return w_out, U_out
    if N <= _DENSE_EIG_MAX_N or k >= N // 4:
        for i in range(R):
            w_out[i], U_out[i] = normalized_top_eigenvectors(A[i], k)
        return w_out, U_out
    dtype = np.result_type(A.dtype, np.float32)
    b = k - 1
    max_dim = min(max_dim, N - 1)
    # Row 0 of the basis is v1 (deflation by orthogonality); room for the usual ~20 b Krylov
    # vectors, grown on demand (a large empty buffer costs page faults).
    cap = 1 + min(max_dim, 24 * b) + b
    Q = np.empty((R, cap, N), dtype=dtype)
    Q[:, 0] = v1
    H = np.zeros((R, cap, cap))
    rng = np.random.default_rng(N)
    start = np.broadcast_to(rng.standard_normal((b, N)).astype(dtype), (R, b, N)).copy()
    start -= (start @ Q[:, :1].transpose(0, 2, 1)) @ Q[:, :1]
    X, _ = _orthonormal_rows(start, Q[:, :1], rng)
    inv_row = (1.0 / sqrt_d)[:, None, :].astype(dtype)
    done = np.zeros(R, dtype=bool)
    m, step = 1, 0
    # Ritz pairs converge after about 20 steps on Hopkins-sized windows. The residuals fall
    # geometrically, so after two checks the next one is put where the slowest item should be
    # done: the small eigenproblems of a check cost about as much as a Lanczos step.
    next_check, last_gap, last_step = (12 if b == 1 else 9), None, 0
    while True:
        if m + b > cap:
            cap = min(2 * cap, 1 + max_dim + b)
            Q = np.concatenate([Q, np.empty((R, cap - Q.shape[1], N), dtype=dtype)], axis=1)
            H = np.pad(H, ((0, 0), (0, cap - H.shape[1]), (0, cap - H.shape[2])))
        Xs = X * inv_row
        if b > 1 and A[0].nbytes > _GEMM_MAX_BYTES:
            # A matrix far beyond the cache: a product per Krylov vector (gemv) streams it
            # faster than one thin product (gemm) for the block, which repacks it.
            Y = np.empty_like(Xs)
            for j in range(b):
                np.matmul(Xs[:, j:j + 1], A, out=Y[:, j:j + 1])
        else:
            Y = Xs @ A
        Y *= inv_row
        Q[:, m:m + b] = X
        m += b
        step += 1
        C = Y @ Q[:, :m].transpose(0, 2, 1)
        H[:, m - b:m, :m] = C
        H[:, :m, m - b:m] = C.transpose(0, 2, 1)
        # Next block: the new directions of M Q (C holds their coefficients on Q already).
        Y -= C @ Q[:, :m]
        X, T = _orthonormal_rows(Y, Q[:, :m], rng)
        last = m + b > max_dim
        if step >= next_check or last:
            todo = np.flatnonzero(~done)
            # The Ritz problem without row 0: that is the deflation of (1, v1).
            theta, S = np.linalg.eigh(H[todo, 1:m, 1:m])
            theta, S = theta[:, :-b - 1:-1], S[:, :, :-b - 1:-1]
            # M Q^T = Q^T H + X^T T e_m^T: the residual of Ritz vector Q^T s is T s_last.
            res = T[todo] @ S[:, -b:, :]
            excess = np.einsum('rbk,rbk->rk', res, res) / np.maximum((tol * theta) ** 2, 1e-300)
            ok = (excess <= 1.0).all(axis=1)
            # log10 of how far the slowest pair of every item still is from the tolerance.
            gap = 0.5 * np.log10(np.maximum(excess.max(axis=1), 1e-300))
            wait = 2
            if last_gap is not None:
                rate = (last_gap - gap) / max(step - last_step, 1)
                need = gap[~ok] / np.maximum(rate[~ok], 1e-3)
                wait = int(np.clip(np.ceil(need.max()), 1, 4)) if need.size else 1
            last_gap, last_step = gap[~ok], step
            next_check = step + wait
            for i, th, s_i in zip(todo[ok], theta[ok], S[ok]):
                w_out[i, 1:], U_out[i, :, 1:] = th, Q[i, 1:m].T @ s_i.astype(dtype)
            done[todo[ok]] = True
            if done.all():
                return w_out, U_out
        if last:
            for i in np.flatnonzero(~done):
                w_out[i], U_out[i] = normalized_top_eigenvectors(A[i], k)
            return w_out, U_out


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


def nystrom_extension(V, landmarks, A, w, U, alpha=3.0, out=None):
    """(N, k) Nystrom extension to all rows of V of eigenpairs (w, U) of the landmarks' normalised A.

    The normalised-cut eigenvectors computed on the m x m affinity A of the landmark rows of V
    only (for many ranks at once) are extended to every row by the Nystrom formula (Fowlkes,
    Belongie, Chung & Malik, PAMI 2004, eq. 4; Bengio et al. 2004): y(x) = sum_j A(x, j) u_j /
    (sqrt(d_j) w), up to a per-row factor that the row normalisation before k-means removes.
    O(N m) instead of O(N^2). out: optional float32 (N, m) buffer.
    """
    V = np.asarray(V, dtype=float)
    # Degrees as a matrix-vector product (far faster than a float64 sum over float32 A).
    d = (A @ np.ones(A.shape[1], dtype=A.dtype)).astype(float)
    inv = 1.0 / np.sqrt(np.maximum(d, np.finfo(float).tiny))
    C = powered_affinity(V, alpha, out=out, V_cols=V[landmarks])
    # Eigenvalues near zero would blow their (useless) coordinates up: floor them.
    P = (U * inv[:, None]) / np.maximum(w, 1e-6)[None, :]
    return (C @ P.astype(C.dtype)).astype(float)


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


def _sq_dist(Y, c):
    """(B, N) squared distances of the rows of Y (B, N, dim) to the points c (B, dim), axis by axis."""
    d2 = (Y[:, :, 0] - c[:, 0, None]) ** 2
    for a in range(1, Y.shape[2]):
        d2 += (Y[:, :, a] - c[:, a, None]) ** 2
    return d2


def _kmeans_pp_starts(Y, first, u):
    """(B, k, dim) k-means++ seedings (_kmeans_pp) of every Y[b] (B, N, dim) from drawn numbers.

    first (B,): the index of the first centre; u (B, k - 1): the uniforms that pick the others
    in proportion to the squared distance (Arthur & Vassilvitskii 2007). None when a seeding
    runs out of distinct points, where _kmeans_pp draws differently.
    """
    B, N, dim = Y.shape
    k = u.shape[1] + 1
    rows = np.arange(B)
    centres = np.empty((B, k, dim))
    centres[:, 0] = Y[rows, first]
    d2 = _sq_dist(Y, centres[:, 0])
    for j in range(1, k):
        total = d2.sum(axis=1)
        if not (total > 0).all():
            return None
        # searchsorted(cumsum / total, u, side='right') of every row at once (cumsum is sorted).
        i = (np.cumsum(d2, axis=1) / total[:, None] <= u[:, j - 1, None]).sum(axis=1)
        centres[:, j] = Y[rows, np.minimum(i, N - 1)]
        if j + 1 < k:
            np.minimum(d2, _sq_dist(Y, centres[:, j]), out=d2)
    return centres


def _lloyd_batch(Y, centres, n_iter):
    """_lloyd of every Y[b] (B, N, dim) from centres[b] at once: labels (B, N), costs (B,) (inf: emptied)."""
    B, k, dim = centres.shape
    N = Y.shape[1]
    sq = (Y ** 2).sum(axis=2)
    labels = np.zeros((B, N), dtype=np.int64)
    failed = np.zeros(B, dtype=bool)
    run = np.arange(B)
    ids = np.arange(k)[None, :, None]
    for it in range(n_iter):
        Yr, C = Y[run], centres[run]
        d2 = sq[run][:, :, None] - 2.0 * Yr @ C.transpose(0, 2, 1) + (C ** 2).sum(axis=2)[:, None, :]
        new = d2.argmin(axis=2)
        if it:
            moved = (new != labels[run]).any(axis=1)
            if not moved.all():
                run, new, Yr = run[moved], new[moved], Yr[moved]
                if not run.size:
                    break
        labels[run] = new
        onehot = new[:, None, :] == ids
        counts = onehot.sum(axis=2)
        empty = (counts == 0).any(axis=1)
        if empty.any():
            failed[run[empty]] = True
            run, onehot, counts, Yr = run[~empty], onehot[~empty], counts[~empty], Yr[~empty]
            if not run.size:
                break
        # Cluster sums as one product with the k x N indicator (np.add.at is an unbuffered loop).
        centres[run] = (onehot.astype(Y.dtype) @ Yr) / counts[:, :, None]
    # Within-cluster sums of squares, axis by axis (equal partitions give equal costs).
    costs = np.zeros(B)
    rows = np.arange(B)[:, None]
    for a in range(dim):
        costs += ((Y[:, :, a] - centres[:, :, a][rows, labels]) ** 2).sum(axis=1)
    costs[failed] = np.inf
    return labels, costs


def _kmeans_fallback(Y, k):
    """Labels when every start emptied a cluster (fewer distinct points than k): split by the first axis."""
    return np.minimum((np.argsort(np.argsort(Y[:, 0])) * k) // max(len(Y), 1), k - 1).astype(np.int64)


def _kmeans_sequential(Y, k, rng, n_init, n_iter):
    """kmeans, one _kmeans_pp + _lloyd run after the other (the reference the batched runs follow)."""
    best_cost, best = np.inf, None
    if len(Y) >= k:
        for _ in range(n_init):
            out = _lloyd(Y, _kmeans_pp(Y, k, rng), n_iter)
            if out is not None and out[1] < best_cost:
                best, best_cost = out[0], out[1]
    return _kmeans_fallback(Y, k) if best is None else best.astype(np.int64)


def kmeans_many(Ys, rng, n_init=3, n_iter=50):
    """[kmeans(Y, Y.shape[1], rng, n_init) for Y in Ys], the calls in that order, run together.

    Every call's k is its number of columns. The random numbers are drawn in the order the
    successive calls would draw them (per start one integer, then k - 1 uniforms), and the
    starts of all calls with the same k are seeded and iterated as one batch: the same seeds,
    iterations and choices as the calls one by one, with a fraction of the Python overhead.
    """
    Ys = [np.asarray(Y, dtype=float) for Y in Ys]
    saved = rng.bit_generator.state
    draws = []
    for Y in Ys:
        k = Y.shape[1]
        if len(Y) < k or n_init < 1:
            draws.append(None)
            continue
        first = np.empty(n_init, dtype=np.int64)
        u = np.empty((n_init, k - 1))
        for s in range(n_init):
            first[s] = rng.integers(len(Y))
            u[s] = rng.random(k - 1)
        draws.append((first, u))
    out = [None] * len(Ys)
    groups = {}
    for i, (Y, dr) in enumerate(zip(Ys, draws)):
        if dr is None:
            out[i] = _kmeans_fallback(Y, Y.shape[1])
        else:
            groups.setdefault(Y.shape, []).append(i)
    for shape, idx in groups.items():
        Yb = np.repeat(np.stack([Ys[i] for i in idx]), n_init, axis=0)
        starts = _kmeans_pp_starts(Yb, np.concatenate([draws[i][0] for i in idx]),
                                   np.concatenate([draws[i][1] for i in idx]))
        if starts is None:
            # A seeding ran out of distinct points: _kmeans_pp draws differently there, so
            # replay every call one by one from the same random state.
            rng.bit_generator.state = saved
            return [_kmeans_sequential(Y, Y.shape[1], rng, n_init, n_iter) for Y in Ys]
        labels, costs = _lloyd_batch(Yb, starts, n_iter)
        for j, i in enumerate(idx):
            # The first start of the lowest cost, as the sequential loop keeps it.
            b = j * n_init + int(np.argmin(costs[j * n_init:(j + 1) * n_init]))
            out[i] = labels[b].copy() if np.isfinite(costs[b]) else _kmeans_fallback(Ys[i], shape[1])
    return out


def kmeans(Y, k, rng, n_init=3, n_iter=50):
    """Labels (N,) of the best of n_init k-means++ runs (lowest within-cluster sum of squares).

    The runs go together (kmeans_many): the same seeds, iterations and choice as n_init
    sequential _kmeans_pp + _lloyd runs, with a fraction of the calls.
    """
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] != k:
        # kmeans_many reads k from the columns; other shapes take the plain loop.
        return _kmeans_sequential(Y, k, rng, n_init, n_iter)
    return kmeans_many([Y], rng, n_init, n_iter)[0]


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
