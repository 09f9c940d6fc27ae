"""Shape and motion of one rigid object by factorization (Costeira & Kanade 1998, section 2.2).

Gauge (the factorization fixes rotations only up to R_f -> R_f G for one orthogonal G):
rotations are expressed relative to frame 0, so rotations[0] = I and shape is the
object in the camera axes of frame 0, centred on its centroid. Orthography leaves one
more ambiguity, the depth mirror (Necker reversal): R_f -> D R_f D, shape -> D shape with
D = diag(1, 1, -1) reproduces every image exactly. We pick the mirror whose shape has a
non-negative third moment of depth, sum_p z_p^3 >= 0, one choice for all frames.
Relative rotations R_f R_0^T are therefore comparable to ground truth up to that mirror.

Degeneracies (section 8): a plane (registered rank 2, or rank 3 with a third singular
value below FLAT_RATIO of the second, or below DRIFT_FLAT_RATIO when that third direction is
tracker drift: _flat) keeps a tilt-sign ambiguity in every frame under
orthography; it is resolved by smooth motion over the whole window (_continuous_mirrors)
and stays weak where the plane turns little out of its own plane (its tilt is then hardly
constrained over a 30-frame window). A weak-perspective plane is solved as an orthographic
one, its scale per frame read from the largest singular value of its in-plane block. Lines,
translating objects, fewer than 4 fully observed points or fewer than 3 frames leave the
rotation undetermined: identity.

Translations: (u_bar_f, v_bar_f, 0) under orthography (eq. 14: the origin at the centroid
makes the translation column of M the image centroid). Under weak perspective the
scales s_f (mean 1) give (u_bar_f / s_f, v_bar_f / s_f, 1 / s_f): the depth as a
multiple of the mean depth, which is all an affine camera tells.
"""
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ms_ros.core.rank import noise_energy, rank_from_singular_values
from ms_ros.core.trajectories import measurement_matrix

_MIRROR = np.diag([1.0, 1.0, -1.0])
# A registered rank 3 whose third singular value is below this fraction of the second is taken
# for a plane (section 8). Tracker drift is correlated in time: it fills a third direction of
# W* far above the noise the tracker reports, and the general metric upgrade then turns it
# into depth. Measured on the synthetic scenes: planes 0.000-0.006, boxes >= 0.007 (a box
# seen mostly by one face and turning slowly), a 35 x 300 px rod 0.016-0.038.
FLAT_RATIO = 0.006
# Up to DRIFT_FLAT_RATIO a rank 3 is also taken for a plane when its third direction looks like
# tracker drift rather than depth: the fourth singular value is above DRIFT_TAIL of the third,
# and its direction in time (the left singular vector, per u and v block) is smooth, lag-1
# autocorrelation above DRIFT_AUTOCORRELATION. Sensor noise is white (about 0 on feature
# bags, -0.33..0.05 on a face-on box); KLT drift is a random walk per track (0.86-0.96 on the
# thin rod through render + KLT, whose general fits then drift 3-11 deg over 30 frames).
DRIFT_FLAT_RATIO = 0.03
DRIFT_TAIL = 0.5
DRIFT_AUTOCORRELATION = 0.5


@dataclass
class ObjectMotion:
    """Per-object motion and shape; never NaN (section 2.2)."""

    rotations: np.ndarray      # (F, 3, 3) proper rotations, object -> camera optical frame
    translations: np.ndarray   # (F, 3) centroid; depth only up to the affine camera's scale
    shape: np.ndarray          # (3, P) points about the centroid, frame-0 camera axes
    rank: int                  # rank of the registered measurements (0..3)
    degenerate: str            # 'general' | 'planar' | 'linear' | 'translational'
    scales: np.ndarray = field(default=None)  # (F,) weak-perspective scale s_f (1 = orthographic)
    residual: float = 0.0      # rms image reprojection error, pixels


def _constraint_rows(a, b):
    """Coefficients g with a L b^T = g . l for symmetric L, l = (L11, L12, L13, L22, L23, L33)."""
    return np.stack([a[:, 0] * b[:, 0], a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0],
                     a[:, 0] * b[:, 2] + a[:, 2] * b[:, 0], a[:, 1] * b[:, 1],
                     a[:, 1] * b[:, 2] + a[:, 2] * b[:, 1], a[:, 2] * b[:, 2]], axis=1)


def metric_upgrade(M_hat, camera='orthographic', weights=None):
    """A with M = M_hat A satisfying the rotation constraints in least squares (eqs. 10-11).

    L = A A^T is solved linearly; A follows from the eigen-decomposition of L with negative
    eigenvalues clipped to zero. Weak perspective (scaled orthography) replaces the unit
    norms by equal norms per frame and fixes the mean squared scale to 1. weights (F,): of
    each frame's constraints (how well its rows are known), None = all alike.
    """
    F = M_hat.shape[0] // 2
    a, b = M_hat[:F], M_hat[F:]
    if weights is not None:
        # Each frame's constraints are quadratic in its rows: weigh them by scaling the rows.
        w = np.sqrt(np.sqrt(np.asarray(weights, float)))[:, None]
        a, b = a * w, b * w
    gaa, gbb, gab = _constraint_rows(a, a), _constraint_rows(b, b), _constraint_rows(a, b)
    if camera == 'orthographic':
        G = np.vstack([gaa, gbb, gab])
        unit = np.ones(F) if weights is None else np.sqrt(np.asarray(weights, float))
        rhs = np.concatenate([unit, unit, np.zeros(F)])
    elif camera == 'weak-perspective':
        # The scale equation is one row against 2F: weight it like F rows.
        norm = np.sqrt(F) * (gaa + gbb).sum(axis=0) / (2 * F)
        G = np.vstack([gaa - gbb, gab, norm])
        rhs = np.concatenate([np.zeros(2 * F), [np.sqrt(F)]])
    else:
        raise ValueError(f"camera must be 'orthographic' or 'weak-perspective', got {camera!r}")
    l = np.linalg.lstsq(G, rhs, rcond=None)[0]
    L = np.array([[l[0], l[1], l[2]], [l[1], l[3], l[4]], [l[2], l[4], l[5]]])
    w, E = np.linalg.eigh(L)
    return E * np.sqrt(np.clip(w, 0.0, None))


def planar_metric_upgrade(M_hat):
    """B with M_hat B = the in-plane columns of the rotation rows of a planar object (section 8).

    For a plane, W* = M_hat S_hat has rank 2 and M_hat B holds the first two columns of
    i_f, j_f: the leading 2 x 2 block N_f of a rotation (in the object's plane axes),
    whose largest singular value is exactly 1. L = B B^T solves
    lambda_max(A_f L A_f^T) = 1 for every frame (A_f = rows f, F+f of M_hat) in least
    squares (the rank-2 counterpart of eqs. 10-11). With a free scale per frame (weak
    perspective) these constraints vanish; a weak-perspective plane is solved as an
    orthographic one, and its scale per frame read afterwards (_solve).
    """
    F = M_hat.shape[0] // 2
    A = np.stack([M_hat[:F], M_hat[F:]], axis=1)                     # (F, 2, 2)
    # det(I - A L A^T) = 1 - tr(A^T A L) + det(A)^2 det(L) = 0 is linear in (L, det L):
    # solve it with det L as a free unknown, then refine on the exact constraint.
    AtA = np.einsum('fij,fik->fjk', A, A)
    G = np.column_stack([AtA[:, 0, 0], 2 * AtA[:, 0, 1], AtA[:, 1, 1], -np.linalg.det(A) ** 2])
    l0 = np.linalg.lstsq(G, np.ones(F), rcond=None)[0][:3]
    a, b = A[:, 0], A[:, 1]
    rows = np.concatenate([_sym2_rows(a, a), _sym2_rows(a, b), _sym2_rows(b, b)])
    l, cost = _refine_planar(rows, l0)
    l = _least_tilt(A, rows, l, cost)
    w, E = np.linalg.eigh(np.array([[l[0], l[1]], [l[1], l[2]]]))
    return E * np.sqrt(np.clip(w, 0.0, None))


# _least_tilt acts only on a fit that least squares left near the edge-on end (L's eigenvalue
# ratio at most _LEAST_TILT_RATIO; _PLANAR_MIN_RATIO bounds it) over _LEAST_TILT_FRAMES frames
# or more. Measured on the image pipeline: the planar-linear rod's fits that need it sit at
# 0.02-0.22 (seed 18 passes at 0.22, not at 0.15), the one face of a leaving box at 0.23-0.37
# over 30-42 frames (enter-leave 26's leaving box 4.3 -> 7.9 deg with no ratio bar), of a
# hidden one over 3-5 frames (occlusion 17's far box 1.4 -> 10.7 deg with no frame bar).
_LEAST_TILT_RATIO = 0.22
_LEAST_TILT_FRAMES = 20
# ... and only when the constraints leave a family of tilts: shrunk along its foreshortened
# axis to half, the misfit rises by under this factor (strips rolling about their length:
# 1.0-1.3; slowly turning tilted planes 1.55-3.5, near-frontal ones 2-9, others 8-200000).
_FLAT_SHRINK = 0.5
_FLAT_RISE = 1.4
# How far along the family the least-tilt search goes, and what the face-on fit may cost, as
# factors of the least-squares misfit.
_LEAST_TILT_COST = 2.0
_FACE_ON_COST = 2.0


def _least_tilt(A, G, l, cost):
    """l, or the least tilted member of the family of planes that fit the constraints as well.

    A plane that turns about one of its own axes (a strip rolling about its length) shows its
    tilt only as a foreshortening of the other, and an affine camera cannot tell a wide strip
    steeply tilted from a narrow one tilted less: lambda_max = 1 holds along a whole family
    L = B (I + (k^2 - 1) y y^T) B^T, a straight line in l (section 8). Least squares lands
    anywhere on it, most often at the near-edge-on end (_PLANAR_MIN_RATIO), where every frame
    is tilted ~78 deg and a roll of 30 deg reads as 5 (planar-linear images, the rod's face).
    The data bound the other end only, where the least tilted frame is face-on (beyond it that
    frame's second singular value exceeds 1): that is the member taken. Steps: the family's
    direction (from B's foreshortened axis y, or the misfit's flat direction, the Jacobian's
    null vector, which is better where l is near edge-on and By small); a test that the misfit
    stays flat along it (_FLAT_SHRINK, _FLAT_RISE), else l; the largest stretch k within
    _LEAST_TILT_COST of the misfit; from there the fit with that frame face-on (_face_on), if
    its misfit stays within _FACE_ON_COST. A prior, not a measurement: the face of a box seen
    at 35 deg over few tracks also fits a flat family, hence the gates above. A: (F, 2, 2) rows
    of M_hat per frame; G: the constraint rows of _planar_residual.
    """
    w, E = np.linalg.eigh(np.array([[l[0], l[1]], [l[1], l[2]]]))
    if not (w[0] > 0 and w[0] <= _LEAST_TILT_RATIO * w[1] and A.shape[0] >= _LEAST_TILT_FRAMES):
        return l
    B = E * np.sqrt(w)
    _, sv, Vt = np.linalg.svd(A @ B)
    Y = Vt[:, 1, :]                                  # each frame's foreshortened direction
    # Signs from the most foreshortened frame: near face-on a frame's direction is noise.
    ref = Y[np.argmin(sv[:, 1] / sv[:, 0])]
    y = (Y * np.where(Y @ ref < 0, -1.0, 1.0)[:, None]).mean(axis=0)
    if not np.linalg.norm(y) > 0:
        return l
    By = B @ (y / np.linalg.norm(y))
    v_shape = np.array([By[0] ** 2, By[0] * By[1], By[1] ** 2])
    null = np.linalg.svd(_planar_residual(G, l)[1])[2][-1]

    def misfit(k, v):
        return _planar_misfit(G, l + (k * k - 1.0) * v)

    v = min((v_shape, null * (null @ v_shape)), key=lambda v: misfit(_FLAT_SHRINK, v))
    if not misfit(_FLAT_SHRINK, v) <= _FLAT_RISE * cost + 1e-12:
        return l                                     # the constraints fix this plane's tilt

    def fits(k):
        return misfit(k, v) <= _LEAST_TILT_COST * cost + 1e-12

    lo, hi = 1.0, 1.1
    while fits(hi) and hi < 1e3:
        lo, hi = hi, 2.0 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    stretched = l + (lo * lo - 1.0) * v
    face_on = _face_on(G, stretched)
    return face_on if _planar_misfit(G, face_on) <= _FACE_ON_COST * cost + 1e-12 else stretched


def _face_on(G, l):
    """l refined on the constraints of _planar_residual plus one: the frame least tilted at l
    seen face-on (there lambda_min = 1 as well)."""
    f = int(np.argmax(_planar_eigen(G, l, upper=False)[0]))

    def residual(x):
        r, J = _planar_residual(G, x)
        r_min, J_min = _planar_eigen(G, x, upper=False)
        return np.append(r, r_min[f]), np.vstack([J, J_min[f]])

    return _levenberg_marquardt(residual, l, _definite if _definite(l) else None)[0]


def _planar_residual(G, l):
    """lambda_max(N_f) - 1 (F,) and its Jacobian (F, 3) in l = (L11, L12, L22)."""
    return _planar_eigen(G, l, upper=True)


def _planar_misfit(G, l):
    """Sum of squares of _planar_residual at l."""
    r, _ = _planar_residual(G, l)
    return float(r @ r)


def _planar_eigen(G, l, upper):
    """lambda_max(N_f) - 1 (upper) or lambda_min(N_f) - 1 (F,), and its Jacobian (F, 3) in l.

    N_f = A_f L A_f^T is linear in l: its entries p, q, r are G @ l with G = (Gp, Gq, Gr)
    stacked (3F, 3), and lambda = (p + r) / 2 +- sqrt(((p - r) / 2)^2 + q^2).
    """
    F = G.shape[0] // 3
    Gp, Gq, Gr = G[:F], G[F:2 * F], G[2 * F:]
    x = G @ l
    p, q, r = x[:F], x[F:2 * F], x[2 * F:]
    h = 0.5 * (p - r)
    disc = np.sqrt(h * h + q * q)
    sign = 1.0 if upper else -1.0
    J = 0.5 * (Gp + Gr) + sign * (0.5 * h[:, None] * (Gp - Gr) + q[:, None] * Gq) / np.maximum(disc, 1e-300)[:, None]
    return 0.5 * (p + r) + sign * disc - 1.0, J


def _refine_planar(G, l, iterations=50, ftol=1e-8, xtol=1e-8):
    """(l, cost): Levenberg-Marquardt on lambda_max(A_f L A_f^T) = 1 with the analytic Jacobian.

    Three unknowns: a small loop on closed forms is several times cheaper than
    scipy.optimize.least_squares with its numerical Jacobian, and reaches the same minimum.
    G: the constraint rows of _planar_residual.
    """
    # L = B B^T is positive semi-definite: from a definite start, steps stay definite (with
    # an indefinite L a negative direction lets lambda_max = 1 hold for a degenerate shape).
    keep = _definite if _definite(l) else None
    return _levenberg_marquardt(lambda x: _planar_residual(G, x), l, keep, iterations, ftol, xtol)


def _levenberg_marquardt(residual, x, keep=None, iterations=50, ftol=1e-8, xtol=1e-8):
    """(x, |r(x)|^2) minimising |r|^2, residual(x) -> (r, J); keep(x[:3]): only steps it accepts.

    Written here: a few unknowns with closed-form Jacobians, where a loop of 2 x 2 .. 4 x 4
    solves costs microseconds and scipy's least_squares about a millisecond per call, on a
    path that runs for every planar object on every frame.
    """
    r, J = residual(x)
    cost = float(r @ r)
    mu = 1e-6
    for _ in range(iterations):
        H, g = J.T @ J, J.T @ r
        try:
            step = -np.linalg.solve(H + mu * np.diag(H.diagonal()), g)
        except np.linalg.LinAlgError:
            break
        x_new = x + step
        r_new, J_new = residual(x_new)
        cost_new = float(r_new @ r_new)
        if np.isfinite(cost_new) and cost_new <= cost and (keep is None or keep(x_new[:3])):
            done = (cost - cost_new <= ftol * cost
                    or np.linalg.norm(step) <= xtol * (xtol + np.linalg.norm(x_new)))
            x, r, J, cost = x_new, r_new, J_new, cost_new
            mu = max(mu * 0.1, 1e-12)
            if done:
                break
        else:
            mu *= 10.0
            if mu > 1e8:
                break
    return x, cost


# Smallest eigenvalue ratio of L = B B^T accepted for a plane: the metric shape at most
# 1 / sqrt(ratio) times longer than the image one, i.e. no plane seen within ~80 deg of edge-on.
# Near such a singular L the constraints hold almost exactly for any slowly turning plane
# (a long strip nearly edge-on explains small image changes by tiny turns): it is the
# degenerate answer of short windows, not a view of a textured plane.
_PLANAR_MIN_RATIO = 0.02


def _definite(l):
    """Whether the symmetric 2 x 2 matrix (L11, L12, L22) is positive definite and not near singular."""
    tr, det = l[0] + l[2], l[0] * l[2] - l[1] ** 2
    if not (l[0] > 0 and l[2] > 0 and det > 0):
        return False
    # eigenvalue ratio w_min / w_max >= r  <=>  det >= r / (1 + r)^2 tr^2
    r = _PLANAR_MIN_RATIO
    return bool(det >= r / (1.0 + r) ** 2 * tr * tr)


def _sym2_rows(a, b):
    """Coefficients g with a L b^T = g . (L11, L12, L22) for symmetric 2 x 2 L, rows a, b (F, 2)."""
    return np.column_stack([a[:, 0] * b[:, 0], a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0], a[:, 1] * b[:, 1]])


def _complete_planar_rows(N):
    """(i_f, j_f, sigma_1): rotation rows (F, 3) from their in-plane parts N_f (F, 2, 2), i_z >= 0,
    and each N_f's largest singular value (F,), its scale (1 under orthography).

    The first two rows [N_f x_f] of a rotation are orthonormal: N_f N_f^T + x_f x_f^T = I, so N_f
    has singular values 1 and c_f (the cosine of the tilt) and x_f = +-sqrt(1 - c_f^2) u_f, u_f its
    second left singular vector. Noise breaks sigma_1 = 1; N_f is taken at its singular values
    (1, sigma_2 / sigma_1) first. Completing each row on its own (x_i = sqrt(1 - |n_i|^2)) clips
    one of the two to 0 whenever noise lifts its norm past 1, which near face-on is every other
    frame, and turns the normal's image direction by up to 90 deg.
    """
    U, s, Vt = np.linalg.svd(N)
    c = np.clip(s[:, 1] / np.maximum(s[:, 0], 1e-300), 0.0, 1.0)
    block = np.einsum('fij,fj,fjk->fik', U, np.stack([np.ones_like(c), c], axis=1), Vt)
    x = np.sqrt(1.0 - c * c)[:, None] * U[:, :, 1]
    x = np.where(x[:, :1] < 0, -x, x)
    return np.column_stack([block[:, 0], x[:, 0]]), np.column_stack([block[:, 1], x[:, 1]]), s[:, 0]


def _continuous_mirrors(R):
    """Per-frame choice between R_f and D R_f D (the plane's tilt sign) that moves smoothly.

    The choice minimises the summed squared second differences sum_f ||R_f - 2 R_{f-1} +
    R_{f-2}||^2 over the whole window (Viterbi over the pairs of successive choices), not
    frame by frame: near the fronto-parallel pose both branches lie only twice the tilt
    apart, so one noisy frame misleads a greedy choice, and every later frame follows it.
    Second differences (the rate of turn), since where the plane passes through the
    fronto-parallel pose both branches touch and only the rate tells them apart.
    """
    F = R.shape[0]
    if F < 3:
        return R.copy()
    C = np.stack([R, _MIRROR @ R @ _MIRROR], axis=1)                # (F, 2, 3, 3)
    # d2[f, a, b, c]: cost of choices a, b, c at frames f, f + 1, f + 2.
    d2 = np.sum((C[:-2, :, None, None] - 2.0 * C[1:-1, None, :, None] + C[2:, None, None, :]) ** 2,
                axis=(-2, -1))
    # Frame 0 keeps its branch: mirroring every frame is the global depth mirror (decided later).
    cost = np.array([[0.0, 0.0], [np.inf, np.inf]])                 # (choice f - 1, choice f)
    back = np.zeros((F - 2, 2, 2), np.int64)
    for f in range(F - 2):
        total = cost[:, :, None] + d2[f]                            # (a, b, c)
        back[f] = np.argmin(total, axis=0)
        cost = np.min(total, axis=0)
    choice = np.zeros(F, np.int64)
    choice[-2:] = np.unravel_index(np.argmin(cost), cost.shape)
    for f in range(F - 3, -1, -1):
        choice[f] = back[f, choice[f + 1], choice[f + 2]]
    choice = _smooth_normal_choice(R[:, :2, 2], choice)
    return C[np.arange(F), choice]


def _smooth_normal_choice(n, choice, degree=2, passes=3):
    """Refine per-frame branch choices so the plane normal's image part moves on a low-order curve.

    D R D flips the sign of n_f = (R_f)_{xy,z}, the normal's component across the view. Second
    differences judge a switch by the few frames around it, so a frame whose tilt the noise
    shrinks (both branches almost touch) lets the path cross over at little cost; the true
    normal moves on a smooth curve over the whole window, which a switched path cannot fit.
    Each pass tries flipping every suffix of frames and keeps the flip that lowers the
    residual of a polynomial fit in time most.
    """
    F = n.shape[0]
    if F <= degree + 2:
        return choice
    t = np.linspace(-1.0, 1.0, F)
    Q = np.linalg.qr(np.vander(t, degree + 1))[0]
    P = np.eye(F) - Q @ Q.T                                        # residual projector
    choice = choice.copy()
    for _ in range(passes):
        y = np.where(choice[:, None] == 1, -n, n)                  # (F, 2) chosen normals
        r = P @ y
        # P (mask_k * y) for every suffix start k: reverse cumulative sums of P[:, f] y_f.
        Z = np.cumsum((P[:, :, None] * y[None])[:, ::-1], axis=1)[:, ::-1]   # (F rows, k, 2)
        res = np.sum((r[:, None, :] - 2.0 * Z) ** 2, axis=(0, 2))  # residual after flipping f >= k
        k = int(np.argmin(res[1:])) + 1
        if not res[k] < np.sum(r ** 2) * (1.0 - 1e-9):
            break
        choice[k:] = 1 - choice[k:]
    return choice


def _nearest_rotation(R):
    """Closest proper rotations to (..., 3, 3) matrices (SVD projection onto SO(3))."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def _rotations_from_rows(M):
    """R_f from rows i_f, j_f of M completed by k_f = i_f x j_f; the scales |i_f|, |j_f|."""
    F = M.shape[0] // 2
    i, j = M[:F], M[F:]
    ni, nj = np.linalg.norm(i, axis=1), np.linalg.norm(j, axis=1)
    scales = 0.5 * (ni + nj)
    ok = (ni > 1e-12) & (nj > 1e-12)
    i_u = np.where(ok[:, None], i / np.where(ok, ni, 1.0)[:, None], [1.0, 0.0, 0.0])
    j_u = np.where(ok[:, None], j / np.where(ok, nj, 1.0)[:, None], [0.0, 1.0, 0.0])
    R = _nearest_rotation(np.stack([i_u, j_u, np.cross(i_u, j_u)], axis=1))
    return R, np.where(ok, scales, 1.0)


def _shape_from_motion(R, scales, C):
    """Least-squares 3-D points given the projection rows s_f [i_f; j_f] (eq. 4 with M known)."""
    M = np.concatenate([scales[:, None] * R[:, 0], scales[:, None] * R[:, 1]], axis=0)
    Wr = measurement_matrix(C)
    # Normal equations: M is 2F x 3 with near-orthogonal columns, so they are well conditioned
    # and far cheaper than lstsq's SVD over the n right-hand sides.
    # A tiny ridge keeps it solvable when every frame shows the same view (no depth
    # direction in M): the depth of the points then comes out 0 instead of an exception.
    MtM = M.T @ M
    return np.linalg.solve(MtM + 1e-10 * np.trace(MtM) * np.eye(3), M.T @ Wr)


def svd_by_gram(Wr, top=None):
    """Singular values (descending) and left vectors of Wr from its smaller Gram matrix.

    W* is 2F x n with n often far above 2F: eigh of the 2F x 2F (or n x n) Gram matrix is
    several times cheaper than an SVD, and squaring costs only eps * s_max^2 of accuracy,
    far below the noise energy the rank test compares with. With top = r only the r
    leading pairs are computed, and one last value carries the rest of the energy,
    sqrt(||W*||_F^2 - sum of the r leading s^2): enough for a rank test capped at r
    (section 9 needs the tail sums only).
    """
    m, n = Wr.shape
    small = m <= n
    G = Wr @ Wr.T if small else Wr.T @ Wr
    k = G.shape[0]
    if top is not None and k > 2 * top + 2:
        w, E = scipy.linalg.eigh(G, subset_by_index=[k - top, k - 1], check_finite=False, driver='evr')
        w, E = w[::-1], E[:, ::-1]
        rest = max(float(np.trace(G)) - float(np.sum(np.clip(w, 0.0, None))), 0.0)
        w = np.append(w, rest)
    else:
        w, E = np.linalg.eigh(G)
        w, E = w[::-1], E[:, ::-1]
    s = np.sqrt(np.clip(w, 0.0, None))
    if small:
        return s, E
    return s, Wr @ E / np.where(s[:E.shape[1]] > 0, s[:E.shape[1]], 1.0)


@dataclass
class _Registered:
    """The registered measurements of one object and their rank (eqs. 12-14, section 9)."""

    X: np.ndarray
    observed: np.ndarray
    complete: np.ndarray
    centroid: np.ndarray
    C: np.ndarray
    rank: int
    degenerate: str
    s: np.ndarray = None
    U: np.ndarray = None


def _register(X_obj, sigma=1.0, T=1.0):
    """Centroid, registered points W* and the noise-model rank of one object's trajectories."""
    X = np.asarray(X_obj, dtype=float)
    if X.ndim != 3 or X.shape[2] != 2:
        raise ValueError(f'trajectories must have shape (F, P, 2), got {X.shape}')
    F, P, _ = X.shape
    observed = np.isfinite(X).all(axis=2)
    complete = observed.all(axis=0)
    Xc = X[:, complete]
    n = Xc.shape[1]
    if n:
        centroid = Xc.mean(axis=1)                                   # w_bar, eq. 12
    elif observed.any():
        counts = np.maximum(observed.sum(axis=1), 1)[:, None]
        centroid = np.where(observed[..., None], X, 0.0).sum(axis=1) / counts
        centroid[~observed.any(axis=1)] = np.nanmean(X[observed], axis=0)
    else:
        centroid = np.zeros((F, 2))
    C = Xc - centroid[:, None, :]                                    # registered points
    reg = _Registered(X, observed, complete, centroid, C, 0, 'translational')
    if F >= 2 and n >= 2:
        # n points about their centroid leave n - 1 degrees of freedom per row.
        sig = np.asarray(sigma, dtype=float)
        sig = sig[complete] if sig.ndim else sig                     # per-point std (P,)
        noise = noise_energy(sig, F, n) * (n - 1) / n
        motion = C - C.mean(axis=0)
        if np.sum(motion ** 2) > T * noise:
            Wr = measurement_matrix(C)                               # W* (2F x n)
            reg.s, reg.U = svd_by_gram(Wr, top=4)
            reg.rank = rank_from_singular_values(reg.s, noise, T, min_rank=1, max_rank=3)
            if reg.rank == 3 and _flat(reg.s, reg.U):
                reg.rank = 2
            reg.degenerate = {3: 'general', 2: 'planar', 1: 'linear'}[reg.rank]
    return reg


def _flat(s, U):
    """Whether a rank-3 W* (singular values s, left vectors U) is a plane: its third singular
    value below FLAT_RATIO of the second, or below DRIFT_FLAT_RATIO with a third direction
    that is tracker drift (DRIFT_TAIL, DRIFT_AUTOCORRELATION)."""
    if s[2] < FLAT_RATIO * s[1]:
        return True
    if s.size < 4 or U.shape[1] < 4 or not (s[2] < DRIFT_FLAT_RATIO * s[1] and s[3] > DRIFT_TAIL * s[2]):
        return False
    u4 = U[:, 3]
    half = u4.size // 2                                              # u rows, then v rows (eq. 1)
    blocks = (u4[:half], u4[half:])
    ac = np.mean([float(b[1:] @ b[:-1]) / max(float(b @ b), 1e-300) for b in blocks])
    return bool(ac > DRIFT_AUTOCORRELATION)


def recover_shape_and_motion(X_obj, camera='orthographic', sigma=1.0, T=1.0):
    """Rotations, translations and shape of one rigid object from X_obj (F, P, 2) (section 2.2).

    Registered measurements: the origin sits at the object's centroid (p_bar = 0), so the
    translation column of M is the image centroid w_bar (eqs. 12-14) and is removed from W;
    the rest W* = M S has rank 3, factorised by SVD (eqs. 5-6) and upgraded to metric by
    eqs. 10-11. The rank (and so the degeneracy, section 8) comes from the noise model of
    section 9 with pixel std sigma (scalar or (P,)). Only fully observed points enter the factorization;
    the others get their 3-D position by least squares on their observed frames.
    """
    if camera not in ('orthographic', 'weak-perspective'):
        raise ValueError(f"camera must be 'orthographic' or 'weak-perspective', got {camera!r}")
    X = np.asarray(X_obj, dtype=float)
    if X.ndim != 3 or X.shape[2] != 2:
        raise ValueError(f'trajectories must have shape (F, P, 2), got {X.shape}')
    return _solve(_register(X, sigma, T), camera)


def _solve(reg, camera):
    """ObjectMotion from registered measurements under one camera model (eqs. 5-16, section 8)."""
    X, observed, complete, centroid, C = reg.X, reg.observed, reg.complete, reg.centroid, reg.C
    F, P, _ = X.shape
    n = C.shape[1]
    degenerate = reg.degenerate
    ones = np.ones(F)
    scales = ones.copy()
    # A plane's rotations follow from its orthographic constraints (planar_metric_upgrade); under
    # weak perspective its scales from the in-plane blocks afterwards.
    plane_solvable = degenerate == 'planar' and F >= 3 and n >= 4
    if degenerate == 'general':
        M_hat = reg.U[:, :3] * np.sqrt(reg.s[:3])                    # eq. 6
        M = M_hat @ metric_upgrade(M_hat, camera)                    # eqs. 9-11
        R, scales = _rotations_from_rows(M)
        scales = ones.copy() if camera == 'orthographic' else scales / scales.mean()
    elif plane_solvable:
        M_hat = reg.U[:, :2] * np.sqrt(reg.s[:2])
        B = planar_metric_upgrade(M_hat)
        i, j, s1 = _complete_planar_rows(np.stack([M_hat[:F] @ B, M_hat[F:] @ B], axis=1))
        if camera == 'weak-perspective':
            # N_f = s_f x (a block with singular values 1, cos tilt): s_f is its largest one.
            scales = s1 / s1.mean()
        R = _continuous_mirrors(_nearest_rotation(np.stack([i, j, np.cross(i, j)], axis=1)))
    if degenerate == 'general' or plane_solvable:
        R = R @ R[0].T                                               # gauge: R_0 = I
        shape = _shape_from_motion(R, scales, C)
        if np.sum(shape[2] ** 3) < 0:                                # the depth mirror
            R = _MIRROR @ R @ _MIRROR
            shape = _MIRROR @ shape
    else:
        # Rotation undetermined (section 8): identity, shape as seen in frame 0.
        R = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
        shape = np.vstack([C[0].T, np.zeros((1, n))]) if F else np.zeros((3, n))

    full_shape = np.zeros((3, P))
    full_shape[:, complete] = shape
    _fill_partial_shape(X, observed, complete, centroid, R, scales, full_shape)

    translations = np.zeros((F, 3))
    translations[:, :2] = centroid / scales[:, None]
    if camera == 'weak-perspective':
        translations[:, 2] = 1.0 / scales                           # depth / mean depth
    proj = scales[:, None, None] * np.einsum('fij,jp->fpi', R[:, :2], shape)
    residual = float(np.sqrt(np.mean((proj - C) ** 2))) if C.size else 0.0
    return ObjectMotion(rotations=R, translations=translations, shape=full_shape, rank=reg.rank,
                        degenerate=degenerate, scales=scales, residual=residual)


def _fill_partial_shape(X, observed, complete, centroid, R, scales, shape):
    """3-D points of partly observed features by least squares on their observed frames."""
    for p in np.flatnonzero(~complete):
        rows = observed[:, p]
        if rows.sum() < 2:
            continue
        M = np.concatenate([scales[rows, None] * R[rows, 0], scales[rows, None] * R[rows, 1]])
        c = X[rows, p] - centroid[rows]
        shape[:, p] = np.linalg.lstsq(M, np.concatenate([c[:, 0], c[:, 1]]), rcond=None)[0]
