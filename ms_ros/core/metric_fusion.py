"""An object's metric shape carried from window fit to window fit, not redone by each alone.

Each window's metric upgrade (Costeira & Kanade eqs. 10-11) fixes the depth of the object's
shape from how far the object turns over that window, and for a slow turn it is noisy: the
affine camera's bas-relief ambiguity between depth and turn. Measured on the occlusion scene
(feature tracks, seed 85, far box): successive window fits' shapes, registered on the true
points by an affine map, had singular value ratios (1, 0.999, 0.51), (1, 0.82, 0.82),
(1, 0.997, 0.98), ... (1, 0.44, 0.43): depth halved or doubled from one fit to the next. The
last of them was the shape kept to pose the box while it was hidden, and its poses turned at
half the true rate (median 30-frame error 8.5 deg).

The object does not change shape, so the fits are many noisy measurements of one metric:
  1. the previous shape S_old, on the points it shares with the new fit's S_new (enough of
     them, not a thin set), maps onto it by an affine B (S_new ~ B S_old + t), and back;
  2. S_old's metric read in S_new's coordinates is K_old = B^-T B^-1 (|x|^2 in S_old's axes),
     log-averaged with the one the map back gives (least squares shrinks a map along its
     input's noisy directions; the two shrink in opposite senses), at unit determinant (the
     fit's own scale stands); S_new's own is the identity;
  3. the fused metric is their log-Euclidean weighted mean, K = exp(W/(W+w) log K_old) (the
     mean of SPD matrices that treats a halved and a doubled depth alike), w the fit's depth
     information (pose_tracking.depth_information), W the fused shape's, decayed by FORGET a
     fit (the running mean forgets);
  4. the shape becomes K^1/2 S_new, each frame's projection rows s_f R_f[:2] K^-1/2 (the same
     images), made a scaled rotation again (_rotations_from_rows).
On that scene the fused shapes' ratios were (1, 0.999, 0.93-0.95) over the same fits, and the
far box's median error 8.5 -> 1.7 deg. OnlineSegmenter fuses only the fits of an object that
is hiding (the shape it is kept with then carries the metric of its fits in view); averaged
always, the fits of bodies in full view (which carry themselves) lost accuracy: a box of the
three-bodies scene, seed 66, 0.4 -> 5.4 deg, the rod of planar-linear 1.4 -> 3.2 deg.
Written by hand: no library averages metric upgrades across factorizations.
"""
import numpy as np

from ms_ros.core.shape_motion import ObjectMotion, _rotations_from_rows

# The weight a fused metric keeps from one fit to the next (a fit lands every 2-3 frames).
FORGET = 0.9
# Fewest points a new fit must share with the previous shape to register on it, and the
# largest condition number of the registration either way (two fits that far apart are not
# two noisy views of one metric).
MIN_SHARED = 10
MAX_CONDITION = 10.0
# Nor a shared set thinner than this in its least direction against its largest (a rod, one
# face of a box): its thin coordinates are mostly noise, and so is B along them.
MIN_THICKNESS = 0.25


def _symmetric_powers(K, *powers):
    w, E = np.linalg.eigh(K)
    return [(E * w ** p) @ E.T for p in powers]


def _log_spd(K):
    w, E = np.linalg.eigh(K)
    return (E * np.log(w)) @ E.T


def _exp_sym(L):
    w, E = np.linalg.eigh(L)
    return (E * np.exp(w)) @ E.T


def old_metric(old_ids, old_shape, new_ids, new_shape):
    """K_old (3, 3), unit determinant: the previous shape's metric in the new shape's axes
    (step 1-2 of the module docstring), or None when they share too few points, or the
    registration is ill-conditioned. ids ascending; shapes (3, P), NaN columns ignored."""
    common, ia, ib = np.intersect1d(old_ids, new_ids, return_indices=True)
    So, Sn = old_shape[:, ia], new_shape[:, ib]
    ok = np.isfinite(So).all(axis=0) & np.isfinite(Sn).all(axis=0)
    if np.count_nonzero(ok) < MIN_SHARED:
        return None
    So, Sn = So[:, ok], Sn[:, ok]
    extent = np.linalg.svd(So - So.mean(axis=1, keepdims=True), compute_uv=False)
    if not extent[-1] >= MIN_THICKNESS * extent[0]:
        return None
    # Both ways round: least squares shrinks a map along the directions where its input is
    # noisy (the depth of each point), and the shrinkage compounds from fit to fit; the two
    # regressions shrink in opposite senses and their log-mean cancels it to first order.
    B = _affine_map(So, Sn)                            # Sn ~ B So + t
    B_back = _affine_map(Sn, So)                       # So ~ B_back Sn + t'
    for M in (B, B_back):
        sv = np.linalg.svd(M, compute_uv=False)
        if not (sv[-1] > 0 and sv[0] / sv[-1] <= MAX_CONDITION):
            return None
    B_inv = np.linalg.inv(B)
    K = _exp_sym(0.5 * (_log_spd(B_inv.T @ B_inv) + _log_spd(B_back.T @ B_back)))
    return K / np.cbrt(np.linalg.det(K))


def _affine_map(X, Y):
    """B (3, 3) of the least-squares Y ~ B X + t over the columns of X, Y (3, n)."""
    A = np.column_stack([X.T, np.ones(X.shape[1])])
    Bt, *_ = np.linalg.lstsq(A, Y.T, rcond=None)
    return Bt[:3].T


def fuse(motion, K_old, old_weight, weight, camera='weak-perspective'):
    """(ObjectMotion with the fused shape and rotations, the fused metric's weight) of a
    general window fit `motion` of information `weight` (how strongly its tracks show their
    depth: pose_tracking.depth_information) under `camera` ('orthographic' or
    'weak-perspective'), given the previous shape's metric K_old (old_metric) that carries
    `old_weight`, decayed by FORGET a fit; motion as it was, its own weight, when K_old is None."""
    if K_old is None or not old_weight > 0 or not weight > 0:
        return motion, weight
    old_weight = FORGET * old_weight
    K = _exp_sym(old_weight / (old_weight + weight) * _log_spd(K_old))
    T, T_inv = _symmetric_powers(K, 0.5, -0.5)
    R, s = np.asarray(motion.rotations, float), np.asarray(motion.scales, float)
    rows = s[:, None, None] * R[:, :2] @ T_inv                      # (F, 2, 3), same images
    R_f, s_f = _rotations_from_rows(np.concatenate([rows[:, 0], rows[:, 1]], axis=0))
    # The window's gauge, R_0 = I (shape_motion._solve).
    R0 = R_f[0].copy()
    R_f = R_f @ R0.T
    # Mean scale 1 (orthographic: every scale 1), the shape carrying the rest.
    m = float(s_f.mean())
    shape = m * (R0 @ T @ motion.shape)
    translations = np.asarray(motion.translations, float).copy()
    if camera == 'orthographic':
        s_f = np.ones_like(s_f)
    else:
        # Mean scale 1, as the window's fit has it; the image centroid over the scale and
        # the relative depth 1 / s_f (shape_motion._solve).
        s_f = s_f / m
        centroid = translations[:, :2] * s[:, None]
        translations[:, :2] = centroid / s_f[:, None]
        translations[:, 2] = 1.0 / s_f
    return ObjectMotion(rotations=R_f, translations=translations, shape=shape, rank=motion.rank,
                        degenerate=motion.degenerate, scales=s_f, residual=motion.residual), old_weight + weight
