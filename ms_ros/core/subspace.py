"""Geometric model selection: how well a labelling splits W into affine motion subspaces.

Under an affine camera the trajectories of one rigid body span an affine subspace of
dimension at most 3 of R^2F (Costeira & Kanade 1998, eq. 3: rank 4 with the translation).
A labelling is scored by a silhouette on point-to-subspace distances: every trajectory
should lie much closer to its own object's subspace than to any other's. Unlike the total
fit residual, this does not reward a degenerate (low-rank) object for absorbing points of
another, because those points stay close to the subspace they came from.
"""
import numpy as np
import scipy.linalg

from ms_ros.core.missing import outer_rows


def affine_subspace_distances(W, labels, k, d=3, observed=None):
    """(k, N) squared distances of every column of W to each group's best affine d-subspace.

    With `observed` (a 2F x N mask), W is a completed matrix: the subspaces are fitted to it but
    each column is compared on its observed entries only (least squares over those rows), so
    that filled-in values, which lean towards the group that filled them, do not vote.
    Groups with fewer than d + 2 members get +inf (too few points to fit and check a subspace).
    """
    W = np.asarray(W, dtype=float)
    N = W.shape[1]
    D = np.full((k, N), np.inf)
    if observed is not None and observed.all():
        observed = None
    O = None if observed is None else observed.astype(float)
    for j in range(k):
        members = labels == j
        if members.sum() < d + 2:
            continue
        mean = W[:, members].mean(axis=1, keepdims=True)
        C = W[:, members] - mean
        # Basis of the group's subspace from the small 2F x 2F scatter matrix.
        m = C.shape[0]
        _, U = scipy.linalg.eigh(C @ C.T, subset_by_index=[m - d, m - 1], driver='evr',
                                 check_finite=False)
        R = W - mean
        if O is None:
            P = U.T @ R
            D[j] = np.einsum('ij,ij->j', R, R) - np.einsum('ij,ij->j', P, P)
        else:
            Ro = R * O
            G = (O.T @ outer_rows(U)).reshape(N, d, d) + 1e-9 * np.eye(d)
            b = Ro.T @ U
            c = np.linalg.solve(G, b[..., None])[..., 0]
            # Mean over observed rows, so short and long trajectories compare fairly.
            D[j] = (np.einsum('ij,ij->j', Ro, R) - np.einsum('pi,pi->p', b, c)) / np.maximum(O.sum(0), 1)
        np.maximum(D[j], 0.0, out=D[j])
    return D


def subspace_silhouette(D, labels):
    """Mean over points of (b - a) / max(a, b): a own-subspace, b nearest other subspace distance.

    -inf when a group could not be fitted (see affine_subspace_distances).
    """
    N = D.shape[1]
    idx = np.arange(N)
    a = D[labels, idx]
    if not np.isfinite(a).all():
        return -np.inf
    other = D.copy()
    other[labels, idx] = np.inf
    b = other.min(axis=0)
    if not np.isfinite(b).all():
        return -np.inf
    denom = np.maximum(np.maximum(a, b), np.finfo(float).tiny)
    return float(np.mean((b - a) / denom))


def residual_outliers(D, factor):
    """Mask of points whose RMS distance to every subspace exceeds factor x the median such distance."""
    nearest = np.sqrt(D.min(axis=0))
    finite = np.isfinite(nearest)
    scale = np.median(nearest[finite]) if finite.any() else np.inf
    return nearest > factor * max(scale, np.finfo(float).tiny)


def flag_outliers(W, labels, k, d, factor, observed=None, n_iter=2, trim=0.2, D=None):
    """Labels with gross outliers set to -1, refitting the subspaces without them each round.

    A trajectory far from every object subspace (a tracking failure) would otherwise pull the
    least-squares subspace of its group towards itself and hide. D: the distances of `labels`
    when the caller has them already (affine_subspace_distances(W, labels, k, d, observed)).
    """
    # Start from trimmed fits: each group refitted without its worst-fitting fifth, which
    # removes the pull of any gross outlier while barely moving a clean group's subspace.
    if D is None:
        D = affine_subspace_distances(W, labels, k, d, observed)
    own = D[np.maximum(labels, 0), np.arange(labels.size)]
    flagged = np.zeros(labels.size, dtype=bool)
    for j in range(k):
        members = labels == j
        if members.sum() >= 2 * (d + 2):
            flagged |= members & (own > np.quantile(own[members], 1.0 - trim))
    for _ in range(n_iter):
        D = affine_subspace_distances(W, np.where(flagged, -1, labels), k, d, observed)
        if not np.isfinite(D).any(axis=0).all():
            break
        new = residual_outliers(D, factor)
        if np.array_equal(new, flagged):
            break
        flagged = new
    return np.where(flagged, -1, labels)
