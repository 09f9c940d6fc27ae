"""Geometric model selection: how well a labelling splits W into affine motion subspaces.

Under an affine camera the trajectories of one rigid body span an affine subspace of
dimension at most 3 of R^2F (Costeira & Kanade 1998, eq. 3: rank 4 with the translation).
A labelling is scored by a silhouette on point-to-subspace distances: every trajectory
should lie much closer to its own object's subspace than to any other's. Unlike the total
fit residual, this does not reward a degenerate (low-rank) object for absorbing points of
another, because those points stay close to the subspace they came from.
"""
import contextlib
import functools
import threading

import numpy as np
import scipy.linalg

from ms_ros.core.missing import outer_rows

# A member carrying more than this share of its group's subspace has bent the fit to itself
# (clean groups of 50: at most 0.19; the junk of test_sim: 0.98; a KLT track of enter-leave
# images 2 that fits the other 41 of a degenerate box's tracks 50x worse than any of them: 0.98).
MAX_LEVERAGE = 0.5

_SYEVR, _SYEVR_LWORK = scipy.linalg.get_lapack_funcs(('syevr', 'syevr_lwork'), dtype=np.float64)


@functools.lru_cache(maxsize=256)
def _syevr_work(n):
    """(lwork, liwork) LAPACK asks for an n x n dsyevr (what scipy.linalg.eigh passes)."""
    work, iwork, info = _SYEVR_LWORK(n, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f'dsyevr workspace query failed ({info})')
    return int(work.real), int(iwork)


def top_eigenvectors(S, d):
    """(m, d) eigenvectors of the d largest eigenvalues of the symmetric S, ascending.

    scipy.linalg.eigh(S, subset_by_index=[m - d, m - 1], driver='evr') with the same LAPACK
    call and workspace, so the same numbers, without its argument handling: it runs for every
    group of every candidate labelling, and at 2F x 2F (about 50 x 50) that handling costs as
    much as the decomposition.
    """
    m = S.shape[0]
    lwork, liwork = _syevr_work(m)
    _, U, found, _, info = _SYEVR(S, compute_v=1, range='I', lower=1, il=m - d + 1, iu=m,
                                  lwork=lwork, liwork=liwork)
    if info != 0 or found != d:
        return scipy.linalg.eigh(S, subset_by_index=[m - d, m - 1], driver='evr', check_finite=False)[1]
    return U


_shared = threading.local()


@contextlib.contextmanager
def shared_fits(W):
    """Within this block, every affine_subspace_distances of this very W (no fits argument)
    remembers its groups' fits in one dict: a batch fit's K-subspaces refinements, merges and
    order candidates (online._fit) fit the same groups of one W again and again. The same
    arithmetic on the same numbers, so the same results."""
    previous = getattr(_shared, 'entry', None)
    _shared.entry = (W, {})
    try:
        yield
    finally:
        _shared.entry = previous


def _shared_fits_for(W):
    entry = getattr(_shared, 'entry', None)
    return entry[1] if entry is not None and entry[0] is W else {}


def _group_fit(W, members, d, fits, tag):
    """(mean (2F,), basis (2F, d)) of the affine subspace of W's member columns, kept in fits."""
    key = (tag, d, members.tobytes())
    if key not in fits:
        mean = W[:, members].mean(axis=1)
        C = W[:, members] - mean[:, None]
        # Basis of the group's subspace from the small 2F x 2F scatter matrix.
        fits[key] = (mean, top_eigenvectors(C @ C.T, d))
    return fits[key]


def affine_subspace_distances(W, labels, k, d=3, observed=None, fits=None):
    """(k, N) squared distances of every column of W to each group's best affine d-subspace.

    With `observed` (a 2F x N mask), W is a completed matrix: the subspaces are fitted to it but
    each column is compared on its observed entries only (least squares over those rows), so
    that filled-in values, which lean towards the group that filled them, do not vote.
    Groups with fewer than d + 2 members get +inf (too few points to fit and check a subspace).
    fits: optional dict, kept by the caller for one W, remembering every group's fit by its
    members (candidate labellings often share groups, or are permutations of each other).
    """
    if fits is None:
        fits = _shared_fits_for(W)
    W = np.asarray(W, dtype=float)
    N = W.shape[1]
    D = np.full((k, N), np.inf)
    if observed is not None and observed.all():
        observed = None
    if observed is None:
        return _complete_distances(W, labels, k, d, D, fits)
    O = observed.astype(float)
    for j in range(k):
        members = labels == j
        if members.sum() < d + 2:
            continue
        mean, U = _group_fit(W, members, d, fits, 'observed')
        R = W - mean[:, None]
        Ro = R * O
        G = (O.T @ outer_rows(U)).reshape(N, d, d) + 1e-9 * np.eye(d)
        b = Ro.T @ U
        c = np.linalg.solve(G, b[..., None])[..., 0]
        # Mean over observed rows, so short and long trajectories compare fairly.
        D[j] = (np.einsum('ij,ij->j', Ro, R) - np.einsum('pi,pi->p', b, c)) / np.maximum(O.sum(0), 1)
        np.maximum(D[j], 0.0, out=D[j])
    return D


def _complete_distances(W, labels, k, d, D, fits):
    """affine_subspace_distances of a complete W, filling D (k, N).

    |w - mu|^2 - |U^T (w - mu)|^2 for every group from one product of the stacked means and
    bases with W, instead of a 2F x N residual per group; W is centred first, so the expanded
    squares cancel no worse than the residuals did.
    """
    Wc = W - W.mean(axis=1, keepdims=True)
    fitted = []
    for j in range(k):
        members = labels == j
        if members.sum() < d + 2:
            continue
        fitted.append((j, *_group_fit(Wc, members, d, fits, 'complete')))
    if not fitted:
        return D
    P = np.concatenate([np.column_stack([mu, U]) for _, mu, U in fitted], axis=1).T @ Wc
    sq = np.einsum('ij,ij->j', Wc, Wc)
    for i, (j, mu, U) in enumerate(fitted):
        block = P[i * (d + 1):(i + 1) * (d + 1)]
        Pu = block[1:] - (U.T @ mu)[:, None]
        D[j] = sq - 2.0 * block[0] + mu @ mu - np.einsum('ij,ij->j', Pu, Pu)
        np.maximum(D[j], 0.0, out=D[j])
    return D


def total_distance(D, labels):
    """Sum over labelled trajectories (-1: outliers, left out) of the distance to their own group's subspace.

    D: (k, N) from affine_subspace_distances; the K-subspaces objective.
    """
    cols = np.flatnonzero(labels >= 0)
    return float(D[labels[cols], cols].sum())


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


def subspace_leverage(W, members, d, fits=None):
    """(n_members,) leverage of each member column in its group's best affine d-subspace.

    h_i = sum_k t_ik^2 / sum_i' t_i'k^2 with t the member's coordinates along the subspace's
    principal directions: the share of each direction's energy a member carries (mean d / n).
    fits: as for affine_subspace_distances (the group's fit to W itself, tag 'observed').
    """
    mean, U = _group_fit(W, members, d, {} if fits is None else fits, 'observed')
    T = U.T @ (W[:, members] - mean[:, None])
    return ((T ** 2) / np.maximum((T ** 2).sum(axis=1, keepdims=True), np.finfo(float).tiny)).sum(axis=0)


# Two members whose leverages add up to more than this have bent their group's subspace to
# themselves (bending_members): a pair of tracks that move alike shares the direction it bends.
PAIR_LEVERAGE = 0.8
# Fewest members of a group whose bending members are looked for (4 (d + 2) for d = 3).
BENDING_GROUP = 20
# Three members bent it when their leverages add up to PAIR_LEVERAGE and the least of them
# carries this many times a member's mean share (d / n) (bending_members).
TRIPLE_CONTRAST = 4.0


def bending_members(W, members, d, max_leverage=MAX_LEVERAGE, most=2):
    """Indices (into W's columns) of up to `most` of `members` that bent their group's affine
    d-subspace to themselves: one above max_leverage (subspace_leverage), or two whose
    leverages add up to more than PAIR_LEVERAGE, or three that do and stand out
    (TRIPLE_CONTRAST), then again in the fit without them.

    Two tracks of another motion that move alike (neighbours on an entering box) share the
    direction they bend, each with about half of it (0.52 and 0.45 in the staying box of
    enter-leave images 161, whose own tracks carry at most 0.04). Three share it by thirds
    (a hidden box's last three among the near box's 122 in occlusion 199: 0.33, 0.32 and 0.30,
    the next 0.07), so three whose leverages add up to PAIR_LEVERAGE count when the least of
    them stands out, at TRIPLE_CONTRAST times the mean share (in a small group every member
    of a slow body's piece may carry 0.3). Only in a group of BENDING_GROUP members or more: in
    a smaller one a track at a corner can carry most of a direction (an entering box's 12
    tracks: 0.74).
    """
    members = np.flatnonzero(members) if members.dtype == bool else np.asarray(members)
    out = []
    if members.size < BENDING_GROUP:
        return np.array(out, np.int64)
    keep = np.ones(members.size, bool)
    while len(out) < most:
        cols = members[keep]
        h = subspace_leverage(W, cols, d)
        top = np.argsort(h)[::-1][:3]
        if h[top[0]] > max_leverage:
            found = top[:1]
        elif h[top[:2]].sum() > PAIR_LEVERAGE and most - len(out) >= 2:
            found = top[:2]
        elif (top.size == 3 and h[top].sum() > PAIR_LEVERAGE and most - len(out) >= 3
              and h[top[2]] > TRIPLE_CONTRAST * d / cols.size):
            found = top
        else:
            break
        out.extend(int(c) for c in cols[found])
        keep[np.flatnonzero(keep)[found]] = False
    return np.array(out, np.int64)


def residual_outliers(D, factor):
    """Mask of points whose RMS distance to every subspace exceeds factor x the median such distance."""
    nearest = np.sqrt(D.min(axis=0))
    finite = np.isfinite(nearest)
    scale = np.median(nearest[finite]) if finite.any() else np.inf
    return nearest > factor * max(scale, np.finfo(float).tiny)


def flag_outliers(W, labels, k, d, factor, observed=None, n_iter=2, trim=0.2, D=None,
                  max_leverage=MAX_LEVERAGE, fits=None):
    """Labels with gross outliers set to -1, refitting the subspaces without them each round.

    A trajectory far from every object subspace (a tracking failure) would otherwise pull the
    least-squares subspace of its group towards itself and hide. D: the distances of `labels`
    when the caller has them already (affine_subspace_distances(W, labels, k, d, observed)).
    max_leverage: members above it start flagged too. fits: the caller's cache of group fits
    (affine_subspace_distances).
    """
    if fits is None:
        fits = {}
    # Start from trimmed fits: each group refitted without its worst-fitting fifth, which
    # removes the pull of any gross outlier while barely moving a clean group's subspace.
    if D is None:
        D = affine_subspace_distances(W, labels, k, d, observed, fits=fits)
    D_labels = D
    own = D[np.maximum(labels, 0), np.arange(labels.size)]
    flagged = np.zeros(labels.size, dtype=bool)
    for j in range(k):
        members = labels == j
        if members.sum() >= 2 * (d + 2):
            flagged |= members & (own > np.quantile(own[members], 1.0 - trim))
            # A junk trajectory of large norm can take a direction of its group's subspace
            # for itself and fit it best of all; its leverage gives it away.
            flagged[members] |= subspace_leverage(W, members, d, fits) > max_leverage
    for _ in range(n_iter):
        # Nothing flagged (the usual second round): the fit of `labels` itself, known already.
        D = D_labels if not flagged.any() else affine_subspace_distances(
            W, np.where(flagged, -1, labels), k, d, observed, fits=fits)
        if not np.isfinite(D).any(axis=0).all():
            break
        new = residual_outliers(D, factor)
        if np.array_equal(new, flagged):
            break
        flagged = new
    return np.where(flagged, -1, labels)
