"""Bundle adjustment of a hiding object's recent frames with the points of its known shape held fixed.

While an object is hidden in part (behind another, at the image border) its cached shape
(pose_tracking.ShapeModel) poses it from the points still in view (newest_pose), and the
tracks born on the part that comes back into view join the shape. Triangulated once from the
poses of a few frames that turn little, as they were until this module, the new points'
depths were poor; once they outnumbered the old points in view the poses followed them and
drifted. Measured on the occlusion scene (feature tracks, seed 1): the far box's median
30-frame rotation error was 4.4 deg; with the new points at their true positions, 1.8.

So at each frame the frames posed since the object began to hide are adjusted jointly with
its new points: x_fp = s_f R_f[:2] X_p + c_f (eq. 1 under weak perspective, s_f = 1 under
orthography), least squares with Huber weights, the shape's own points fixed. Those fix the
gauge and the depth scale, so there is none of the bas-relief valley that made a free
adjustment of the same tracks erratic (README, "bundle adjustment"). A prior that the body
turns smoothly (angular acceleration) carries the pose through the frames where the few
points in view (one face of a box, seen face-on) leave its tilt loose.

adjust() is Levenberg-Marquardt with the free points eliminated per point (the Schur
complement of their 3x3 blocks): a dense system of 6 unknowns per frame. Written by hand:
scipy's least_squares has no Schur complement, and its sparse solver took 35 ms an iteration
on 60 frames where this takes a few.
"""
import numpy as np
import scipy.sparse
from scipy.spatial.transform import Rotation

# Huber threshold, in multiples of the tracker's pixel std: tracks the labelling got wrong.
HUBER = 3.0


def _residuals(R, s, c, X, fr, pi, x):
    P = np.einsum('nij,nj->ni', R[fr], X[pi])                 # (n, 3) points in camera axes
    return s[fr, None] * P[:, :2] + c[fr] - x, P


def _huber(r, delta):
    """(per-observation weights, total Huber cost)."""
    norm = np.sqrt(np.sum(r * r, axis=1))
    cost = float(np.sum(np.where(norm <= delta, 0.5 * norm ** 2, delta * (norm - 0.5 * delta))))
    return np.minimum(1.0, delta / np.maximum(norm, 1e-12)), cost


def _accelerations(R, gaps):
    """(F - 2, 3) angular accelerations, rad/frame^2: differences of the turn rates between frames
    `gaps` (F - 1,) frames apart."""
    rates = Rotation.from_matrix(R[1:] @ np.swapaxes(R[:-1], 1, 2)).as_rotvec() / gaps[:, None]
    return (rates[1:] - rates[:-1]) / (0.5 * (gaps[1:] + gaps[:-1]))[:, None]


def _acceleration_rows(gaps):
    """(3 (F - 2), 6 F) Jacobian of _accelerations in the frames' turn unknowns (a small turn
    per frame: exp(d_k) R_k changes turn k by about d_{k+1} - d_k)."""
    F = gaps.size + 1
    D = np.zeros((F - 2, 3, F, 6))
    for k in range(F - 2):
        a, b = 1.0 / gaps[k], 1.0 / gaps[k + 1]
        h = 0.5 * (gaps[k] + gaps[k + 1])
        D[k, :, k, :3] = (a / h) * np.eye(3)
        D[k, :, k + 1, :3] = -((a + b) / h) * np.eye(3)
        D[k, :, k + 2, :3] = (b / h) * np.eye(3)
    return D.reshape(3 * (F - 2), 6 * F)


def adjust(R, s, c, X, fr, pi, x, fixed=None, sigma=0.5, iterations=3, fixed_scale=False, mu=1e-3,
           accel_std=None, gaps=None):
    """(R, s, c, X, rms px) after Levenberg-Marquardt from the given start.

    R (F, 3, 3), s (F,), c (F, 2): each frame's rotation, scale and image offset; X (P, 3) the
    points, fixed (P,) bool those held as given; observation i is point pi[i] seen at x[i]
    (2,) in frame fr[i]. fixed_scale: an orthographic camera (s stays as given). accel_std:
    the std of the angular acceleration, rad/frame^2, of a prior that the body turns smoothly
    (None: none), against the tracker's pixel std sigma; gaps (F - 1,): frames between
    consecutive frames (1 each if None: none dropped).
    """
    R, s, c, X = R.copy(), np.array(s, float), np.array(c, float), np.array(X, float)
    F, n = R.shape[0], fr.size
    free = np.ones(X.shape[0], bool) if fixed is None else ~np.asarray(fixed, bool)
    # Only free points are unknowns: number them, and their observations.
    free_idx = np.cumsum(free) - 1
    n_free = int(free.sum())
    on_free = free[pi]
    qi = free_idx[pi[on_free]]
    delta = HUBER * float(sigma)
    prior = accel_std is not None and F >= 3
    lam2 = (float(sigma) / float(accel_std)) ** 2 if prior else 0.0
    gaps = np.ones(F - 1) if gaps is None else np.maximum(np.asarray(gaps, float), 1e-3)
    D = _acceleration_rows(gaps) if prior else None
    r, Pc = _residuals(R, s, c, X, fr, pi, x)
    w, cost = _huber(r, delta)
    e = _accelerations(R, gaps).ravel() if prior else None
    if prior:
        cost += 0.5 * lam2 * float(e @ e)
    # One-hot maps observation -> frame and -> free point: sums over observations as products.
    to_frame = scipy.sparse.csr_matrix((np.ones(n), (fr, np.arange(n))), shape=(F, n))
    to_point = scipy.sparse.csr_matrix((np.ones(qi.size), (qi, np.arange(qi.size))), shape=(n_free, qi.size))
    for _ in range(iterations):
        # Jacobians per observation: frame unknowns (turn 3, scale 1, offset 2), point unknowns 3.
        Jf = np.zeros((n, 2, 6))
        sf = s[fr]
        Jf[:, 0, 1], Jf[:, 0, 2] = sf * Pc[:, 2], -sf * Pc[:, 1]
        Jf[:, 1, 0], Jf[:, 1, 2] = -sf * Pc[:, 2], sf * Pc[:, 0]
        if not fixed_scale:
            Jf[:, :, 3] = Pc[:, :2]
        Jf[:, 0, 4] = Jf[:, 1, 5] = 1.0
        wJfT = (w[:, None, None] * Jf).transpose(0, 2, 1)
        Jx = sf[on_free, None, None] * R[fr[on_free]][:, :2]                # (m, 2, 3), free points
        wJxT = (w[on_free, None, None] * Jx).transpose(0, 2, 1)
        A = (to_frame @ (wJfT @ Jf).reshape(n, 36)).reshape(F, 6, 6)
        B = (to_point @ (wJxT @ Jx).reshape(-1, 9)).reshape(n_free, 3, 3)
        E = wJfT[on_free] @ Jx                                    # (m, 6, 3)
        gf = to_frame @ (wJfT @ r[:, :, None])[:, :, 0]
        gx = to_point @ (wJxT @ r[on_free, :, None])[:, :, 0]
        if fixed_scale:
            A[:, 3, 3] = 1.0
        Em = np.zeros((F, 6, n_free, 3))
        np.add.at(Em, (fr[on_free], slice(None), qi, slice(None)), E)
        Em = Em.reshape(6 * F, 3 * n_free)
        converged = False
        while True:
            Ad = A + mu * np.einsum('fii->fi', A)[:, :, None] * np.eye(6) + 1e-9 * np.eye(6)
            Bd = B + mu * np.einsum('pii->pi', B)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3)
            Binv = np.linalg.inv(Bd)
            EB = (Em.reshape(6 * F, n_free, 1, 3) @ Binv[None]).reshape(6 * F, 3 * n_free)
            S = -EB @ Em.T
            Sb = S.reshape(F, 6, F, 6)
            Sb[np.arange(F), :, np.arange(F), :] += Ad
            rhs = -gf.ravel() + EB @ gx.ravel()
            if prior:
                S += lam2 * D.T @ D
                rhs -= lam2 * D.T @ e
            try:
                df = np.linalg.solve(S, rhs).reshape(F, 6)
            except np.linalg.LinAlgError:
                return R, s, c, X, float(np.sqrt(np.mean(np.sum(r * r, axis=1)) / 2.0))
            dx = np.einsum('pkl,pl->pk', Binv, -gx - (Em.T @ df.ravel()).reshape(n_free, 3))
            Rn = Rotation.from_rotvec(df[:, :3]).as_matrix() @ R
            sn = s if fixed_scale else s + df[:, 3]
            cn, Xn = c + df[:, 4:], X.copy()
            Xn[free] += dx
            rn, P_new = _residuals(Rn, sn, cn, Xn, fr, pi, x)
            wn, cost_n = _huber(rn, delta)
            en = _accelerations(Rn, gaps).ravel() if prior else None
            if prior:
                cost_n += 0.5 * lam2 * float(en @ en)
            if cost_n < cost and np.all(sn > 0):
                converged = cost - cost_n < 1e-8 * cost
                R, s, c, X, r, Pc, w, cost, e = Rn, sn, cn, Xn, rn, P_new, wn, cost_n, en
                mu = max(mu / 10.0, 1e-9)
                break
            mu *= 10.0
            if mu > 1e6:
                converged = True
                break
        if converged:
            break
    return R, s, c, X, float(np.sqrt(np.mean(np.sum(r * r, axis=1)) / 2.0))


def _point_normals(A, c, tracks, seen):
    """Per track j, the normal equations of A_f X + c_f = x_f over the frames that see it:
    (n, 3, 3) sum_f A_f^T A_f and (n, 3) sum_f A_f^T (x_f - c_f)."""
    G = np.einsum('kn,kab->nab', seen, np.swapaxes(A, 1, 2) @ A)
    b = np.einsum('kn,kia,kni->na', seen, A, np.where(seen[..., None], tracks - c[:, None], 0.0))
    return G, b


def adjust_kept_frames(model, ids, tracks, fixed_scale=False, iterations=3, min_frames=8, min_turn=0.03,
                       max_rms=1.0, accel_std=None, frame_period=None):
    """Adjust a kept ShapeModel's recorded frames and its new points to their tracks; returns
    (R, scale, c, rms px over its points in view) of the newest frame, or None when there is
    too little to adjust.

    model.frames: (stamp, R, s, c) per frame posed from it, oldest first; ids (n,) the
    features to use (the model's and the object's newer ones), tracks (K, n, 2) their image
    points in those K frames (NaN where not seen). The points of the window fit the model
    came from (model.fit_ids) are held fixed; the others are free. Afterwards the frames
    hold their adjusted poses, and a free point seen in at least min_frames frames that turn
    enough to fix its depth (smallest over largest singular value of its stacked s R[:2] at
    least min_turn) and reprojecting within max_rms pixels is in the shape, at its adjusted
    position. frame_period: the stream's frame period in stamp units, for the acceleration
    prior across dropped frames (None: the frames are consecutive).
    """
    ids = np.asarray(ids, np.int64)
    tracks = np.asarray(tracks, float)
    K = len(model.frames)
    if K < 2 or tracks.shape[:2] != (K, ids.size):
        return None
    seen = np.isfinite(tracks).all(axis=2)                              # (K, n)
    in_model = np.isin(ids, model.ids)
    fixed = np.isin(ids, model.fit_ids)
    # A free point needs 3 views to say anything about the poses; fixed points need one.
    use = seen.sum(axis=0) >= np.where(fixed, 1, 3)
    if not (use & fixed).any():
        return None
    ids, tracks, seen, in_model, fixed = ids[use], tracks[:, use], seen[:, use], in_model[use], fixed[use]
    R = np.stack([f[1] for f in model.frames])
    s = np.array([f[2] for f in model.frames], float)
    c = np.stack([f[3] for f in model.frames])
    X = np.empty((ids.size, 3))
    pos = np.searchsorted(model.ids, ids[in_model])
    X[in_model] = model.shape[:, pos].T
    A = s[:, None, None] * R[:, :2]                                     # (K, 2, 3)
    new = ~in_model
    if new.any():
        # Linear triangulation from the recorded poses (eq. 4 solved for one column of S), its
        # depth along the newest view held weakly at the shape's centroid: a few frames that
        # turn little barely fix it.
        G, b = _point_normals(A, c, tracks[:, new], seen[:, new])
        p = 0.1 * s[-1] * R[-1, 2]
        X[new] = np.linalg.solve(G + np.outer(p, p), (b + p * (p @ model.shape.mean(axis=1)))[..., None])[..., 0]
    fr, pi = np.nonzero(seen)
    gaps = None
    if frame_period:
        gaps = np.diff(np.array([f[0] for f in model.frames], float)) / float(frame_period)
    R, s, c, X, _ = adjust(R, s, c, X, fr, pi, tracks[fr, pi], fixed=fixed, sigma=model.sigma,
                           iterations=iterations, fixed_scale=fixed_scale, accel_std=accel_std, gaps=gaps)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(X)) and np.all(s > 0)):
        return None
    model.frames = [(f[0], R[k], float(s[k]), c[k]) for k, f in enumerate(model.frames)]
    # The tests for joining the shape, on the adjusted frames: the singular values of a
    # point's stacked s R[:2] are the square roots of its normal matrix's eigenvalues.
    A = s[:, None, None] * R[:, :2]
    G, _ = _point_normals(A, c, tracks, seen)
    ev = np.linalg.eigvalsh(G)
    turn_ok = ev[:, 0] >= min_turn ** 2 * ev[:, 2]
    resid = np.einsum('kab,nb->kna', A, X) + c[:, None] - tracks                # (K, n, 2)
    n_seen = seen.sum(axis=0)
    rms = np.sqrt(np.where(seen[..., None], resid ** 2, 0.0).sum(axis=(0, 2)) / np.maximum(2 * n_seen, 1))
    accept = ~fixed & (n_seen >= min_frames) & turn_ok & (rms <= max_rms)
    # Points in the model that no longer pass stay where they were.
    update = accept & in_model
    model.shape[:, np.searchsorted(model.ids, ids[update])] = X[update].T
    add = accept & ~in_model
    if add.any():
        all_ids = np.concatenate([model.ids, ids[add]])
        shape = np.concatenate([model.shape, X[add].T], axis=1)
        order = np.argsort(all_ids, kind='stable')
        model.ids, model.shape = all_ids[order], shape[:, order]
    last = fr == K - 1
    r = s[-1] * (X[pi[last]] @ R[-1, :2].T) + c[-1] - tracks[-1, pi[last]]
    return R[-1], float(s[-1]), c[-1], float(np.sqrt(np.mean(r ** 2)))
