"""An object's shape and motion over the whole pose history, its tracks partly missing.

A window's factorization (Costeira & Kanade 1998, section 2.2) sees the object turn only as
far as it turns over the window. The metric upgrade (eqs. 10-11) fixes the depth of the shape
from that turn alone, and for a slow body (a few degrees a window) it comes out compressed or
flat: the affine camera's bas-relief ambiguity between depth and turn, which noise resolves
towards too little depth. The tracks of the window reach back further than the window (they
began earlier; the pose history holds their past), only not all of them over the same frames.

history_motion takes the window's affine shape (eq. 6, the points' 3-D positions up to an
affine map), and over every frame of the history where enough of its points are seen:
  1. the frame's affine projection rows M_f = W_f S^+ over the points seen there (eq. 4 solved
     for M on one frame, with its own centroid, eq. 12, over those points);
  2. one metric upgrade (eqs. 10-11) over all those frames' rows, which see the object turn
     as far as the history does;
  3. each point again by least squares over every frame it is seen in, given the metric rows
     (eq. 4 solved for one column of S);
and 1-3 again from the new shape (alternating least squares, started from the window's fit).
Written by hand: no library factorises with missing data and an affine camera's metric
constraints.
"""
import numpy as np

from ms_ros.core.pose_tracking import OUTLIER_FACTOR
from ms_ros.core.shape_motion import (_MIRROR, ObjectMotion, _complete_planar_rows, _continuous_mirrors,
                                     _nearest_rotation, _rotations_from_rows, metric_upgrade,
                                     planar_metric_upgrade, svd_by_gram)
from ms_ros.core.trajectories import measurement_matrix

# Points of the shape a history frame needs in view for its projection rows.
MIN_POINTS = 6
# Rounds of (rows, upgrade, points).
ROUNDS = 3


def _frame_rows(X, seen, S, min_points):
    """(rows M (F, 2, d), offsets c (F, 2), usable (F,), information (F,)): x_fp ~ M_f S_p + c_f
    over the points seen, for a shape S (d, P) of d = 3 (a body) or 2 (a plane's own axes)."""
    d = S.shape[0]
    F = X.shape[0]
    w = seen.astype(float)                                           # (F, P)
    n = w.sum(axis=1)
    ok = n >= min_points
    nz = np.maximum(n, 1.0)[:, None]
    Sbar = (w @ S.T) / nz                                            # (F, d) centroid of the points seen
    x0 = np.where(seen[..., None], X, 0.0)
    xbar = x0.sum(axis=1) / nz                                       # (F, 2)
    Sc = S.T[None] - Sbar[:, None]                                   # (F, P, d)
    wSc = np.swapaxes(w[..., None] * Sc, 1, 2)                       # (F, d, P)
    G = wSc @ Sc                                                     # (F, d, d)
    B = np.swapaxes(wSc @ (x0 - xbar[:, None]), 1, 2)                # (F, 2, d)
    tr = np.trace(G, axis1=1, axis2=2)
    # A flat set of points leaves a frame's rows undetermined off its plane (section 8).
    ok &= np.linalg.det(G) > 1e-6 * np.maximum(tr, 1e-300) ** d
    M = np.zeros((F, 2, d))
    if ok.any():
        M[ok] = np.linalg.solve(G[ok], np.swapaxes(B[ok], 1, 2)).swapaxes(1, 2)
    c = xbar - np.einsum('fki,fi->fk', M, Sbar)
    # How well each frame's rows are fixed: its worst direction's information (a frame that
    # sees only a thin part of the shape knows its rows off that part poorly).
    info = np.where(ok, np.linalg.eigvalsh(G)[:, 0], 0.0)
    return M, c, ok, info


def _points(X, seen, M, c, S_old):
    """Each point's least-squares position from the rows of the frames it is seen in (S_old where too few)."""
    w = seen.astype(float)
    F, _, d = M.shape
    G = (w.T @ (np.swapaxes(M, 1, 2) @ M).reshape(F, d * d)).reshape(-1, d, d)   # (P, d, d)
    b = (np.where(seen[..., None], X - c[:, None], 0.0) @ M).sum(axis=0)          # (P, d)
    ev = np.linalg.eigvalsh(G)
    ok = ev[:, 0] > 1e-9 * np.maximum(ev[:, -1], 1e-300)
    S = S_old.copy()
    if ok.any():
        S[:, ok] = np.linalg.solve(G[ok], b[ok][..., None])[..., 0].T
    return S


def _misfit(proj, X, seen, sigma):
    """(rms reprojection error over the points seen, the points (P,) that reproject worse than
    OUTLIER_FACTOR times the median and 3 sigma pixels): such a point is taken for a
    mislabelled feature, as pose_tracking does for a window's fit. proj, X: (F, P, 2)."""
    err = np.where(seen[..., None], proj - X, 0.0)
    residual = float(np.sqrt(np.sum(err ** 2) / max(2 * seen.sum(), 1)))
    n_seen = seen.sum(axis=0)
    point_rms = np.sqrt(np.sum(err ** 2, axis=(0, 2)) / np.maximum(2 * n_seen, 1))
    bad = (n_seen > 0) & (point_rms > max(OUTLIER_FACTOR * np.median(point_rms[n_seen > 0]), 3.0 * sigma))
    return residual, bad


def history_motion(X, S_affine, camera='weak-perspective', min_points=MIN_POINTS, rounds=ROUNDS,
                   sigma=0.1, outliers=True):
    """(ObjectMotion over the usable frames, their indices into X) or None.

    X (F, P, 2): the points' image positions over the history, NaN where not seen, oldest
    first; the newest frame must see min_points of them. S_affine (3, P): their shape up to
    an affine map (a window's factorization). The motion's rotations are in the gauge R = I
    at its oldest usable frame, the depth mirror the one with positive skew of depth as in
    recover_shape_and_motion; translations hold the image centroid over the scale and the
    relative depth 1 / s_f (as window_motion publishes them). outliers: one refit without the
    points that reproject worse than OUTLIER_FACTOR times the median (and 3 sigma, pixels);
    their shape columns are NaN.
    """
    X = np.asarray(X, float)
    seen = np.isfinite(X).all(axis=2)
    S = np.asarray(S_affine, float)
    if not seen[-1].sum() >= min_points:
        return None
    upgraded = False
    for _ in range(rounds):
        M, c, ok, info = _frame_rows(X, seen, S, min_points)
        if not ok[-1] or ok.sum() < 3:
            return None
        Mh = np.concatenate([M[ok, 0], M[ok, 1]], axis=0)            # (2F', 3) as eq. 6 stacks them
        A = metric_upgrade(Mh, camera, weights=info[ok] / info[ok].max())
        # An upgrade gone flat (L's weakest eigenvalue clipped: too slow a turn for these rows)
        # is skipped: the round then refines the affine shape over all the frames, and a later
        # round's rows, from that shape, may upgrade.
        if np.linalg.matrix_rank(A) == 3:
            S = np.linalg.solve(A, S)
            M = M @ A
            upgraded = True
        S = _points(X, seen & ok[:, None], M, c, S)
    if not upgraded:
        return None
    S = S - S.mean(axis=1, keepdims=True)
    M, c, ok, _ = _frame_rows(X, seen, S, min_points)
    if not ok[-1] or ok.sum() < 3:
        return None
    idx = np.flatnonzero(ok)
    R, scales = _rotations_from_rows(np.concatenate([M[ok, 0], M[ok, 1]], axis=0))
    if camera == 'orthographic':
        scales = np.ones(idx.size)
    else:
        # Mean scale 1, the shape carrying the rest, as the window's fit has it.
        m = scales.mean()
        scales, S = scales / m, S * m
    # Gauge R = I at the oldest usable frame: R_f R_0^T (R_0 S) = R_f S.
    S = R[0] @ S
    R = R @ R[0].T
    if np.sum(S[2] ** 3) < 0:                                        # the depth mirror
        R, S = _MIRROR @ R @ _MIRROR, _MIRROR @ S
    # The shape in the gauge of the oldest usable frame: R_f S reproduces frame f's image.
    proj = scales[:, None, None] * np.einsum('fij,jp->fpi', R[:, :2], S) + c[idx, None, :]
    residual, bad = _misfit(proj, X[idx], seen[idx], sigma)
    if outliers:
        # The fit is redone without the points _misfit takes for mislabelled features.
        if bad.any() and (~bad).sum() >= min_points:
            X = X.copy()
            X[:, bad] = np.nan
            again = history_motion(X, S_affine, camera, min_points, rounds, sigma, outliers=False)
            if again is not None:
                again[0].shape[:, bad] = np.nan
            return again
    translations = np.column_stack([c[idx] / scales[:, None], 1.0 / scales])
    return ObjectMotion(rotations=R, translations=translations, shape=S, rank=3, degenerate='general',
                        scales=scales, residual=residual), idx


def plane_history_motion(X, S_plane, base, min_points=MIN_POINTS, rounds=ROUNDS, sigma=0.1,
                         outliers=True):
    """(ObjectMotion over the usable frames, their indices into X) or None: history_motion for a
    plane (section 8) under an orthographic camera.

    A window sees a plane that turns little out of its own plane fix its metric shape only to
    within a family (planar_metric_upgrade), and successive windows land at different members
    of it (transparent images: windows of a plane's clean tracks 4-17 deg off over 30 frames).
    The shape is the body's, the same in every frame: over every frame of the pose history,
    with the tracks it had there (most of the plane's tracks through KLT live 20-40 frames),
    the constraints fix it (0.2-0.6 deg off on the same frames). X (F, P, 2): the points' image
    positions, NaN where not seen, oldest first; the newest frame must see min_points of them.
    S_plane (2, base.sum()): the in-plane shape up to an affine map of the points `base` (P,)
    (a window's factorization, affine_shape with rank 2); the other points get theirs from the
    first round's rows. Per round: each frame's 2 x 2 rows, one planar upgrade over them all,
    each point again over every frame it is seen in. Then each frame's rotation from its
    in-plane block (_complete_planar_rows) with its tilt sign chosen by smooth motion
    (_continuous_mirrors), in the gauge R = I at the oldest usable frame and the depth mirror
    of recover_shape_and_motion. outliers: as history_motion's. Written by hand for the same
    reason as history_motion.
    """
    X = np.asarray(X, float)
    seen = np.isfinite(X).all(axis=2)
    base = np.asarray(base, bool)
    P = X.shape[1]
    if not seen[-1].sum() >= min_points:
        return None
    S = np.zeros((2, P))
    S[:, base] = S_plane
    placed = base.copy()
    for _ in range(rounds):
        use = seen & placed[None]
        M, c, ok, _ = _frame_rows(X, use, S, min_points)
        if not ok[-1] or ok.sum() < 3:
            return None
        B = planar_metric_upgrade(np.concatenate([M[ok, 0], M[ok, 1]], axis=0))
        if np.linalg.matrix_rank(B) < 2:
            return None
        S, M = np.linalg.solve(B, S), M @ B
        # Every point seen in a usable frame (its 2 x 2 rows are invertible there).
        placed = placed | (seen & ok[:, None]).any(axis=0)
        S = _points(X, seen & ok[:, None], M, c, S)
    use = seen & placed[None]
    S = S - S[:, placed].mean(axis=1, keepdims=True)
    M, c, ok, _ = _frame_rows(X, use, S, min_points)
    if not ok[-1] or ok.sum() < 3:
        return None
    idx = np.flatnonzero(ok)
    i, j, _ = _complete_planar_rows(M[ok])
    R = _continuous_mirrors(_nearest_rotation(np.stack([i, j, np.cross(i, j)], axis=1)))
    # The plane's own axes (z = 0) in the gauge of the oldest usable frame.
    S3 = R[0] @ np.vstack([S, np.zeros(P)])
    R = R @ R[0].T
    if np.sum(S3[2, placed] ** 3) < 0:                               # the depth mirror
        R, S3 = _MIRROR @ R @ _MIRROR, _MIRROR @ S3
    proj = np.einsum('fij,jp->fpi', R[:, :2], S3) + c[idx, None, :]
    residual, bad = _misfit(proj, X[idx], use[idx], sigma)
    if outliers:
        if bad.any() and (~bad & base).sum() >= min_points:
            keep = ~bad[base]
            again = plane_history_motion(X[:, ~bad], S_plane[:, keep], base[~bad], min_points, rounds,
                                         sigma, outliers=False)
            if again is None:
                return None
            shape = np.full((3, P), np.nan)
            shape[:, ~bad] = again[0].shape
            again[0].shape = shape
            return again
    S3[:, ~placed] = np.nan
    translations = np.column_stack([c[idx], np.ones(idx.size)])
    return ObjectMotion(rotations=R, translations=translations, shape=S3, rank=2, degenerate='planar',
                        scales=np.ones(idx.size), residual=residual), idx


def affine_shape(X, rank=3):
    """(rank, P) shape up to an affine map of complete trajectories X (F, P, 2): eqs. 5-6 without
    the upgrade (rank 2: a plane's, in its own axes)."""
    X = np.asarray(X, float)
    C = X - X.mean(axis=1, keepdims=True)                            # registered, eq. 12
    Wr = measurement_matrix(C)
    # The leading pairs from the smaller Gram matrix (svd_by_gram): S = Sigma^1/2 V^T
    # = Sigma^-1/2 U^T W*.
    s, U = svd_by_gram(Wr, top=rank)
    s = np.where(s[:rank] > 0, s[:rank], 1.0)
    return (U[:, :rank].T @ Wr) / np.sqrt(s)[:, None]
