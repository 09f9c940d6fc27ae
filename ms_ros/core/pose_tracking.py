"""Per-object rotations chained across sliding windows, so that poses of different frames compare.

Each window's factorization (Costeira & Kanade 1998, section 2.2) fixes the rotations of an
object only up to a gauge R_f -> R_f G (recover_shape_and_motion takes R_0 = I at the window
start) and, for an affine camera, up to the depth mirror R_f -> D R_f D, D = diag(1, 1, -1).
Consecutive windows overlap in all but one frame, so the gauge of the new window is the
rotation that carries its rotations onto the ones already published in the overlap:

    R_pub(newest) = R_w(newest) R_w(f_ref)^T R_pub(f_ref)

with f_ref the oldest overlap frame (anchor='oldest'), or the least-squares gauge over every
overlap frame (anchor='all', orthogonal Procrustes, the default: it averages the per-frame
errors of the window instead of trusting one frame), or over every frame with weights falling
linearly from the oldest (anchor='decay'). The mirror of each window is the one whose
predicted rotations agree best with the published ones in the overlap. A new object starts at
R_w(newest): its rotation relative to its pose at the start of its first window.
"""
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ms_ros.core.rotation_filter import rotation_information, rotation_jacobian
from ms_ros.core.shape_motion import (_MIRROR, _nearest_rotation, _register, _solve,
                                     recover_shape_and_motion)
from ms_ros.core.trajectories import measurement_matrix

CAMERA_MODELS = ('orthographic', 'weak-perspective')
ANCHORS = ('oldest', 'all', 'decay')
# Trackers report their localisation std (KLT ~0.1 px); below this the noise model of the rank
# test (section 9) would call every object rank 3, including flat ones.
SIGMA_FLOOR = 0.1
# A point whose reprojection error exceeds this many times the median (and 3 sigma) is taken for
# a mislabelled feature and the object is refitted without it.
OUTLIER_FACTOR = 4.0
# Relative change of the weak-perspective scale (the object's depth) allowed per frame when a
# cached shape poses a frame from the last rotation: a prior, so a flat set of points keeps it.
SCALE_STEP_STD = 0.01
# A track whose distance from the best plane's motion (rank 2 of W*) exceeds this many times its
# own noise energy (2 F sigma^2; chi-square over 2F terms, so 3 is far out in its tail) may be
# foreign to a plane: a rank-3 fit that is rank 2 without at most PLANE_OUTLIERS such tracks is
# a plane, posed without them (_plane_without_foreign_tracks).
PLANE_OUTLIER_RATIO = 3.0
PLANE_OUTLIERS = 2
# Depth mirrors whose alignment costs onto the published rotations lie within this factor are
# a tie, broken by the newest frame's continuity (RotationChains._alignment). Enter-leave
# feature tracks, seed 48: the entering box, which turns little out of the image plane, had
# its long fits' mirror costs within 0.56-0.71 of each other and the choice flipped every
# other fit, each flip a 8-12 deg step where the box turns 0.3 a frame.
MIRROR_TIE = 1.5
# Published frames whose mean turn a frame an object keeps while no frame fixes its rotation
# (RotationChains.update with extrapolate).
EXTRAPOLATION_FRAMES = 10


def window_sigma(sigma, floor=SIGMA_FLOOR):
    """Per-feature pixel std (P,) for an object's window: gaps take the median, all floored.

    Per feature, not one median: the noise energy of section 9 sums sigma_p^2, and trackers
    report a spread of them.
    """
    s = np.asarray(sigma, dtype=float).ravel() if sigma is not None else np.zeros(0)
    known = np.isfinite(s)
    fill = float(np.median(s[known])) if known.any() else 1.0
    return np.maximum(np.where(known, s, fill), float(floor))


def rotation_gauge(R_w, R_pub, anchor='oldest'):
    """G with R_w(f) G ~ R_pub(f) over the overlap (R_w, R_pub: (n, 3, 3), oldest first), per anchor."""
    if anchor == 'oldest':
        return R_w[0].T @ R_pub[0]
    n = R_w.shape[0]
    w = np.ones(n) if anchor == 'all' else np.linspace(1.0, 1.0 / n, n)
    # argmin_G sum_f w_f ||R_w(f) G - R_pub(f)||_F^2 over rotations: Procrustes on sum w R_w^T R_pub.
    return _nearest_rotation(np.einsum('f,fji,fjk->ik', w, R_w, R_pub)[None])[0]


def _plane_without_foreign_tracks(X, reg, sigma):
    """(registration without them, kept (P,) mask) when reg's rank 3 comes from a few foreign
    tracks on a plane, else None.

    A labelling that is 99 % right leaves a plane a track or two of another body. Such a track
    alone lifts W* to rank 3 (the noise test of section 9 counts its energy), and the general
    fit then gives the plane a depth and turn that nothing supports, tens of degrees off. The
    track farthest from the best plane motion (rank 2 of W*), when it is far out of its noise
    (PLANE_OUTLIER_RATIO) and the PLANE_OUTLIERS worst hold half the energy beyond the noise,
    is set aside, up to PLANE_OUTLIERS of them (one at a time: a strong foreign track tilts the
    rank-2 fit towards itself and so pushes others out too); if the rest is rank 2 it is a
    plane (section 8) with outliers. A body's depth spreads over most of its tracks, so it
    rarely gets past the first test, and without a few of them it stays rank 3.
    """
    if reg.rank != 3 or reg.U is None or int(reg.complete.sum()) < 8:
        return None
    F = X.shape[0]
    sig_all = np.maximum(np.broadcast_to(np.asarray(sigma, float), (X.shape[1],)), 1e-12)
    keep = np.ones(X.shape[1], bool)
    for _ in range(PLANE_OUTLIERS):
        Wr = measurement_matrix(reg.C)                               # W* (2F x n)
        U2 = reg.U[:, :2]
        ratio = (np.sum((Wr - U2 @ (U2.T @ Wr)) ** 2, axis=0)
                 / (2 * F * sig_all[keep][reg.complete] ** 2))
        worst = int(np.argmax(ratio))
        excess = np.maximum(ratio - 1.0, 0.0)
        if ratio[worst] <= PLANE_OUTLIER_RATIO or np.sort(excess)[-PLANE_OUTLIERS:].sum() < 0.5 * excess.sum():
            return None                     # (most of a box's tracks share its depth energy)
        keep[np.flatnonzero(keep)[np.flatnonzero(reg.complete)[worst]]] = False
        reg = _register(X[:, keep], sig_all[keep])
        if reg.degenerate == 'planar':
            return reg, keep
        if reg.rank != 3 or reg.U is None:
            return None
    return None


def _with_rejected_columns(motion, kept):
    """motion (fitted to the points `kept` (P,) of a window) with a shape column for every point
    of it: the rejected ones NaN (not part of the body)."""
    shape = np.full((3, kept.size), np.nan)
    shape[:, kept] = motion.shape
    motion.shape = shape
    return motion


def _refit_without_outliers(X, motion, camera, sigma):
    """The motion refitted without points whose reprojection error marks them as mislabelled."""
    complete = np.isfinite(X).all(axis=(0, 2))
    if complete.sum() < 8:
        return motion
    centroid = motion.translations[:, :2] * motion.scales[:, None]
    proj = (motion.scales[:, None, None] * np.einsum('fij,jp->fpi', motion.rotations[:, :2], motion.shape)
            + centroid[:, None, :])
    err = np.sqrt(np.mean(np.sum((proj - X) ** 2, axis=2), axis=0))     # (P,) rms, NaN if partial
    e = err[complete]
    bad = complete & (err > np.maximum(OUTLIER_FACTOR * np.median(e), 3.0 * sigma))
    if not bad.any() or (complete & ~bad).sum() < 6:
        return motion
    sig = sigma[~bad] if np.ndim(sigma) else sigma
    return _with_rejected_columns(recover_shape_and_motion(X[:, ~bad], camera=camera, sigma=sig), ~bad)


def window_motion(X_obj, camera='weak-perspective', sigma=1.0, return_motion=False):
    """(rotations (F, 3, 3) or None if undetermined, (u, v, relative depth) (F, 3)) of one window.

    Section 2.2 with the noise model of section 9 at pixel std sigma; a plane (section 8) under
    weak perspective takes a scale that changes linearly over the window, or none.
    return_motion adds the ObjectMotion (its shape NaN for points rejected as outliers).
    """
    if camera not in CAMERA_MODELS:
        raise ValueError(f'camera_model must be one of {CAMERA_MODELS}, got {camera!r}')
    X = np.asarray(X_obj, dtype=float)
    # One registration and rank test serves both camera models (the rank does not depend on it).
    reg = _register(X, sigma)
    plane = _plane_without_foreign_tracks(X, reg, sigma)
    motion = _solve(reg, camera)
    if plane is not None:
        # Foreign tracks on a plane do not move with it: the rigid rank-3 fit of them all
        # reprojects worse than the plane without them. Tracks that do are the body's own
        # other face (a box seen mostly through one face, its depth carried by a few tracks
        # on the next: three-bodies images 208, 30 x 78 tracks, general 0.03 px, that plane
        # 0.10, posed 11-20 deg off for 25 frames).
        flat = _with_rejected_columns(_solve(plane[0], camera), plane[1])
        if not motion.residual <= flat.residual:
            motion = flat
    if motion.degenerate == 'general':
        motion = _refit_without_outliers(X, motion, camera, sigma)
    n_complete = int(np.isfinite(X).all(axis=(0, 2)).sum())
    determined = X.shape[0] >= 3 and n_complete >= 4 and motion.degenerate in ('general', 'planar')
    rotations = np.asarray(motion.rotations, float) if determined else None
    translations = published_translations(motion)
    if return_motion:
        return rotations, translations, motion
    return rotations, translations


def published_translations(motion):
    """(F, 3) published positions of an ObjectMotion: the image centroid (u, v) and the depth
    relative to the fit's mean depth, 1 / s_f (1 under orthography), the only depth an affine
    camera tells."""
    scales = np.asarray(motion.scales, float)
    return np.column_stack([motion.translations[:, :2] * scales[:, None], 1.0 / scales])


class RotationChains:
    """Published rotation history of every stable object id, and the chaining of new windows.

    update(obj, stamps, R_w) -> the rotation to publish at stamps[-1]; history is kept for the
    last `history` stamps of each object.
    """

    def __init__(self, history=30, anchor='all', smoother=None):
        if anchor not in ANCHORS:
            raise ValueError(f'anchor must be one of {ANCHORS}, got {anchor!r}')
        self.history = int(history)
        self.anchor = anchor
        # A RotationFilter (rotation_filter) the measured rotations pass through before they
        # are published; None publishes them as measured.
        self.smoother = smoother
        self._chains = {}            # object id -> {stamp: R (3, 3)}, insertion = time order
        # Of the last update(): (window rotation at the newest frame under the chosen depth
        # mirror, whether that mirror was D), for carrying the window's shape into the chain gauge.
        self.last_window = None

    def reset(self):
        self._chains.clear()
        if self.smoother is not None:
            self.smoother.reset()

    def __contains__(self, obj):
        return int(obj) in self._chains

    def published(self, obj):
        """(stamps (n,), rotations (n, 3, 3)) published for obj, oldest first."""
        chain = self._chains.get(int(obj), {})
        if not chain:
            return np.zeros(0, np.int64), np.zeros((0, 3, 3))
        return np.fromiter(chain, np.int64, len(chain)), np.stack(list(chain.values()))

    def _alignment(self, chain, stamps, R_w, anchor):
        """(cost, G, mirror, frames in common) of window rotations R_w at stamps onto the chain's
        published ones: the depth mirror and gauge G with R_w (mirrored) G nearest to them over
        their common frames (the newest stamp excluded), cost its summed squared misfit; None
        without common frames."""
        pub_stamps = np.fromiter(chain, np.int64, len(chain)) if chain else np.zeros(0, np.int64)
        common, in_win, in_pub = np.intersect1d(stamps[:-1], pub_stamps, return_indices=True)
        if common.size == 0:
            return None
        R_pub = np.stack(list(chain.values()))[in_pub]
        Rw = R_w[in_win]
        options = []
        for mirror in (False, True):
            Rm = _MIRROR @ Rw @ _MIRROR if mirror else Rw
            G = rotation_gauge(Rm, R_pub, anchor or self.anchor)
            options.append((float(np.sum((Rm @ G - R_pub) ** 2)), G, mirror, common.size))
        lo, hi = sorted(options, key=lambda o: o[0])
        if hi[0] < MIRROR_TIE * lo[0]:
            # Mirrors that fit the published frames nearly alike (a body that turns little out
            # of the image plane fixes its depth sign weakly): the one that continues the
            # published rotation at the newest frame, else the choice flips fit to fit and each
            # flip jumps.
            last = next(reversed(chain.values()))

            def step(option):
                _, G, mirror, _ = option
                newest = _nearest_rotation(((_MIRROR @ R_w[-1] @ _MIRROR if mirror else R_w[-1]) @ G)[None])[0]
                return Rotation.from_matrix(newest @ last.T).magnitude()
            lo = min(options, key=step)
        return lo

    def overlap_cost(self, obj, stamps, R_w, anchor=None):
        """Mean squared misfit of window rotations R_w at stamps onto obj's published ones over
        their common frames, at the mirror and gauge update would choose; None without common
        frames."""
        aligned = self._alignment(self._chains.get(int(obj), {}), np.asarray(stamps, np.int64),
                                  np.asarray(R_w, float), anchor)
        return None if aligned is None else aligned[0] / aligned[3]

    def update(self, obj, stamps, R_w, anchor=None, information=None, extrapolate=False, smooth=True):
        """Rotation of obj at stamps[-1] in the object's chained gauge; R_w None = undetermined.

        An undetermined window (a translating object, a line) holds the last published rotation:
        over a window the rank test calls translational, the object did not turn. With
        extrapolate (a frame that says nothing of the rotation: too few tracks, a fit set
        aside) it turns on at its recent rate instead (_extrapolated).
        information: of the newest frame's rotation R_w[-1] in camera axes, for the smoother
        (rotation_information; under the depth mirror it reads D I D). smooth: publish the
        smoother's rotation (else the measured one; the smoother still takes it in).
        """
        obj = int(obj)
        stamps = np.asarray(stamps, np.int64)
        chain = self._chains.setdefault(obj, {})
        newest = int(stamps[-1])
        self.last_window = None
        if R_w is None:
            predicted = self._extrapolated(obj, chain, newest, smooth) if extrapolate else None
            if predicted is not None:
                return self._store(chain, newest, predicted)
            R = next(reversed(chain.values())) if chain else np.eye(3)
        else:
            R, newest_R, mirror = self._chained(chain, stamps, np.asarray(R_w, float), anchor)
            self.last_window = (newest_R, mirror)
            if mirror and information is not None:
                information = _MIRROR @ information @ _MIRROR
        return self.record(obj, newest, R, information if R_w is not None else None, smooth)

    def _extrapolated(self, obj, chain, stamp, smooth=True):
        """obj's rotation at stamp turned on at its rate: the smoother's (smooth), or the mean
        turn a frame over the last EXTRAPOLATION_FRAMES published; None without enough of them."""
        if self.smoother is not None and smooth:
            return self.smoother.predict(obj, stamp)
        step = self.mean_turn(obj, EXTRAPOLATION_FRAMES)
        if step is None:
            return None
        return Rotation.from_rotvec(step).as_matrix() @ next(reversed(chain.values()))

    def mean_turn(self, obj, frames):
        """Rotation vector (3,) of obj's mean turn a published frame over its last `frames`
        published ones, None with no more than that many published."""
        chain = self._chains.get(int(obj), {})
        if len(chain) <= frames:
            return None
        Rs = list(chain.values())
        return Rotation.from_matrix(Rs[-1] @ Rs[-1 - frames].T).as_rotvec() / frames

    def _chained(self, chain, stamps, R_w, anchor):
        """(rotation at stamps[-1] in the chain's gauge, the window's newest rotation under the
        chosen depth mirror, whether that mirror is D) of window rotations R_w."""
        aligned = self._alignment(chain, stamps, R_w, anchor)
        if aligned is None:
            return R_w[-1], R_w[-1], False
        _, G, mirror, _ = aligned
        newest_R = _MIRROR @ R_w[-1] @ _MIRROR if mirror else R_w[-1]
        return _nearest_rotation((newest_R @ G)[None])[0], newest_R, mirror

    def step_deg(self, obj, stamps, R_w, anchor=None):
        """Angle (deg) from obj's last published rotation to the one update(stamps, R_w) would
        chain (before the smoother); None when nothing is published yet."""
        chain = self._chains.get(int(obj), {})
        if not chain:
            return None
        R = self._chained(chain, np.asarray(stamps, np.int64), np.asarray(R_w, float), anchor)[0]
        return float(np.degrees(Rotation.from_matrix(R @ next(reversed(chain.values())).T).magnitude()))

    def record(self, obj, stamp, R, information=None, smooth=True):
        """Publish R for obj at stamp (already in the chain's gauge), through the smoother if
        there is one (information: of R in camera axes, None = its default); returns what was
        published. smooth False: R as measured, which the smoother takes in all the same (so
        that it knows the motion when it is next asked)."""
        if self.smoother is not None:
            filtered = self.smoother.step(obj, stamp, R, information)
            R = filtered if smooth else R
        return self._store(self._chains.setdefault(int(obj), {}), stamp, R)

    def _store(self, chain, stamp, R):
        chain[int(stamp)] = R
        while len(chain) > self.history:
            del chain[next(iter(chain))]
        return R

    def prune(self, oldest_stamp):
        """Forget objects whose newest published stamp is older than oldest_stamp."""
        for obj in [o for o, c in self._chains.items() if not c or next(reversed(c)) < oldest_stamp]:
            del self._chains[obj]
            if self.smoother is not None:
                self.smoother.forget(obj)


def acceleration_level(stamps, rotations, period, lag=10, min_lag=3):
    """RMS angular acceleration (rad/frame^2) of a published rotation history (stamps (n,),
    rotations (n, 3, 3), oldest first; period: of a frame in stamp units), None when it spans
    fewer than 2 min_lag frames.

    Turn rates over `lag` frames (fewer on a short history), differenced as many frames apart:
    over 10 frames the chain's frame-to-frame errors (a few tenths of a degree) add about 1e-4,
    while a body that wobbles (its rate changing sign within a second) shows several 1e-3.
    """
    t = (np.asarray(stamps, float) - float(stamps[0])) / float(period)
    R = np.asarray(rotations, float)
    if t.size < 2:
        return None
    lag = min(int(lag), int(round(t[-1])) // 2)
    if lag < min_lag:
        return None

    def over_lag(times, diff):
        j = np.searchsorted(times, times + lag - 0.5)
        i = np.flatnonzero(j < times.size)
        j = j[i]
        return 0.5 * (times[i] + times[j]), diff(i, j) / (times[j] - times[i])[:, None]

    mid, rates = over_lag(t, lambda i, j: Rotation.from_matrix(R[j] @ np.swapaxes(R[i], 1, 2)).as_rotvec())
    if mid.size < 2:
        return None
    _, acc = over_lag(mid, lambda i, j: rates[j] - rates[i])
    if acc.size == 0:
        return None
    return float(np.sqrt(np.mean(np.sum(acc ** 2, axis=1))))


@dataclass
class ShapeModel:
    """An object's 3-D points in its chained gauge, for per-frame poses between window fits."""

    ids: np.ndarray          # (P,) ascending feature ids
    shape: np.ndarray        # (3, P): R_pub(f) @ shape[:, p] + t = point p in camera axes (scaled)
    residual: float          # rms image error of the window fit, pixels
    sigma: float = SIGMA_FLOOR  # median tracker std of its features at the fit, pixels
    age: int = 0             # frames since the window fit
    scale: float = None      # image scale s of the last frame posed from it (weak perspective)
    kept: bool = False       # kept while its object hides (OnlineSegmenter._weaker_than)
    span: int = 0            # frames of the window fit it came from
    # How strongly the fit's tracks showed their depth (depth_information of its complete tracks).
    depth_info: float = 0.0
    # The information (depth_information) of the window fits whose metric its shape carries
    # (metric_fusion.fuse).
    fused_weight: float = 0.0
    # While kept: per posed frame (stamp, R (3, 3), s, c (2,)), image = s R[:2] @ shape + c.
    frames: list = field(default_factory=list)
    # The ids of the window fit's own points (the others were added while kept).
    fit_ids: np.ndarray = None
    # While kept: the std of the angular acceleration (rad/frame^2) of the prior that carries
    # its poses (anchored_adjustment), set from the object's published motion when it is kept.
    accel_std: float = None

    def __post_init__(self):
        if self.fit_ids is None:
            self.fit_ids = self.ids.copy()


def shape_model(ids, motion, R_pub, last_window, sigma=SIGMA_FLOOR):
    """ShapeModel of the window fit `motion` whose newest rotation the chain published as R_pub.

    The chain publishes R_pub = R_m G for the window rotation R_m under the chosen depth
    mirror (last_window = RotationChains.last_window of that update, None: nothing chained);
    the window's shape S_m (mirrored alike) then reads S_pub = R_pub^T R_m S_m in the chain
    gauge, so that R_pub S_pub reproduces the window's image of the newest frame (eq. 4).
    """
    # Only a general (rank-3) body: a plane's per-frame tilt sign (section 8) needs the window.
    if last_window is None or motion.degenerate != 'general':
        return None
    R_m, mirrored = last_window
    ids = np.asarray(ids, np.int64)
    keep = np.isfinite(motion.shape).all(axis=0)
    S = motion.shape[:, keep]
    S = _MIRROR @ S if mirrored else S
    order = np.argsort(ids[keep])
    return ShapeModel(ids[keep][order], (R_pub.T @ R_m @ S)[:, order],
                      float(motion.residual), float(np.median(sigma)))


def depth_information(X, sigma=SIGMA_FLOOR):
    """How strongly complete tracks X (F, P, 2) show their third dimension: s_3(W*)^2 / sigma^2.

    The third singular value of the registered measurements W* (eqs. 12-14) is what fixes the
    points' depths; it grows with how far the object turns over the frames, the square root
    of their number and the points' depth spread. Read off the data, not the fit: the metric
    upgrade of a slow turn trades depth against turn (the bas-relief ambiguity), so a fit's
    own turn overstates the windows that fix depth worst.
    """
    X = np.asarray(X, float)
    if X.ndim != 3 or X.shape[0] < 2 or X.shape[1] < 4 or not np.isfinite(X).all():
        return 0.0
    C = X - X.mean(axis=1, keepdims=True)
    Wr = measurement_matrix(C)
    # s_3^2: the third eigenvalue of the smaller Gram matrix (a fraction of an SVD's cost).
    w = np.linalg.eigvalsh(Wr @ Wr.T if Wr.shape[0] <= Wr.shape[1] else Wr.T @ Wr)
    return float(max(w[-3], 0.0)) / float(np.median(sigma)) ** 2


def newest_pose(model, ids, u, v, camera='weak-perspective', min_points=6, prior=None):
    """(R (3, 3), t (u, v, relative depth), rms px, features matched) of the newest frame from a cached shape, or None.

    The per-frame half of the factorization: with the shape S known, the frame's motion rows
    are the least-squares M_f = W*_f S^+ (eq. 4 solved for M on one frame), over the model's
    features still in view, then the rotation rows as in eqs. 10-11 (normalised, completed by
    i x j, projected onto SO(3)). One pass of outlier rejection (OUTLIER_FACTOR) drops
    features the labelling got wrong.

    prior: the last published rotation. With it the rotation is solved with orthonormal rows
    from it and from the model's last scale, which may change by SCALE_STEP_STD a frame
    (_rotation_from_prior): that poses a flat or thin set of the model's points too (the one
    face of a box the rest of which is hidden).
    """
    found, pos = _in_model(model, ids)
    ic = np.flatnonzero(found)
    im = pos[ic]
    if im.size < max(min_points, 4):
        return None
    S = model.shape[:, im]
    x = np.column_stack([np.asarray(u, float)[ic], np.asarray(v, float)[ic]])
    keep = np.ones(im.size, bool)
    for attempt in range(2):
        Sk, xk = S[:, keep], x[keep]
        S_bar, x_bar = Sk.mean(axis=1, keepdims=True), xk.mean(axis=0)
        Sc, xc = Sk - S_bar, xk - x_bar
        R = None
        if prior is not None:
            if camera == 'orthographic':
                R, s = _rotation_from_prior(Sc, xc, prior, 1.0)
            else:
                R, s = _rotation_from_prior(Sc, xc, prior, model.scale, scale_std=SCALE_STEP_STD,
                                            sigma=model.sigma)
        if R is None:
            R, s = _frame_rotation(Sc, xc)
        if R is None:
            return None
        proj = s * (R[:2] @ (S - S_bar)).T + x_bar
        err = np.sqrt(np.sum((proj - x) ** 2, axis=1))
        if attempt == 0:
            bad = err > max(OUTLIER_FACTOR * np.median(err), 3.0 * model.sigma)
            if not bad.any() or (~bad).sum() < max(min_points, 4):
                break
            keep = ~bad
    rms = float(np.sqrt(np.mean(err[keep] ** 2) / 2.0))
    depth = 1.0 if camera == 'orthographic' else 1.0 / s
    model.scale = float(s)
    return R, np.array([x_bar[0], x_bar[1], depth]), rms, int(im.size)


def model_information(model, R, ids, rms, camera='weak-perspective'):
    """Information (3, 3) of a frame's rotation R posed from model over its points with `ids` in view.

    Per point the std is the larger of the tracker's and the pose's rms (the shape has errors
    of its own); see rotation_filter.rotation_information.
    """
    found, pos = _in_model(model, ids)
    if found.sum() < 3 or model.scale is None:
        return None
    points = np.asarray(R, float) @ model.shape[:, pos[found]]
    return rotation_information(points, model.scale, max(model.sigma, float(rms)),
                                fixed_scale=camera == 'orthographic')


def window_information(motion, camera='weak-perspective', sigma=SIGMA_FLOOR):
    """Information (3, 3) of a window fit's newest rotation from its shape (rotation_information),
    None for a plane: its rotations come from the metric constraints over the window's frames
    (section 8), not from its shape in one frame, which does not see its tilt."""
    if motion is None or motion.scales is None or motion.degenerate != 'general':
        return None
    shape = motion.shape[:, np.isfinite(motion.shape).all(axis=0)]
    if shape.shape[1] < 3:
        return None
    points = np.asarray(motion.rotations[-1], float) @ shape
    return rotation_information(points, float(motion.scales[-1]),
                                max(float(np.median(sigma)), float(motion.residual)),
                                fixed_scale=camera == 'orthographic')


def _in_model(model, ids):
    """(whether each id has a point in the model, its column there where it has)."""
    ids = np.asarray(ids, np.int64)
    pos = np.minimum(np.searchsorted(model.ids, ids), max(model.ids.size - 1, 0))
    found = model.ids[pos] == ids if model.ids.size else np.zeros(ids.size, bool)
    return found, pos


def frame_projection(model, R, ids, u, v):
    """(A (2, 3), c (2,)) of a frame posed at rotation R from model: image = A @ shape + c.

    A = s R[:2] at the model's scale; c is the median offset over the model's points in view.
    """
    found, pos = _in_model(model, ids)
    A = model.scale * np.asarray(R, float)[:2]
    x = np.column_stack([np.asarray(u, float)[found], np.asarray(v, float)[found]])
    c = np.median(x - (A @ model.shape[:, pos[found]]).T, axis=0)
    return A, c


def _rotation_from_prior(Sc, xc, prior, scale, iterations=6, scale_std=None, sigma=SIGMA_FLOOR):
    """(R, scale) of one frame from centred shape Sc (3, n) and image points xc (n, 2), by
    Gauss-Newton on the rotation from `prior` (the last published one), from the last scale.

    For a point set that is flat or nearly so (the one face of a box whose other faces are
    hidden) the unconstrained rows M_f = W_f S^+ are fixed only on its plane, and a plane's
    tilt only up to sign (C-K section 8), under weak perspective only with the scale given:
    with the rows kept orthonormal, the scale near the last frame's (an object's depth
    changes little per frame) and the start at the last rotation, the solution is the one
    continuous with it. scale_std: the relative change of scale a frame allows (a prior of
    that std on it against the points' pixel std sigma), None = the scale held.
    """
    if scale is None or not scale > 0:
        return None, 1.0
    R = np.asarray(prior, float)
    s0 = s = float(scale)
    for _ in range(iterations):
        P = R @ Sc                                              # (3, n) points in camera axes
        r = (s * P[:2] - xc.T).T.ravel()                        # (2n,) residual, u then v per point
        J = rotation_jacobian(P, s)
        if scale_std is not None:
            # The scale's column d(image)/ds = P[:2], and the prior's row, in pixel units.
            w = float(sigma) / (float(scale_std) * s0)
            J = np.vstack([np.column_stack([J, P[:2].T.ravel()]), [0.0, 0.0, 0.0, w]])
            r = np.append(r, w * (s - s0))
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        R = _nearest_rotation((Rotation.from_rotvec(step[:3]).as_matrix() @ R)[None])[0]
        if scale_std is not None:
            s = max(s + float(step[3]), 0.5 * s0)
        if np.linalg.norm(step) < 1e-9:
            break
    return R, s


def _frame_rotation(Sc, xc):
    """(R, scale) of one frame from centred shape Sc (3, n) and image points xc (n, 2); R None if undetermined."""
    G = Sc @ Sc.T
    # A shape gone flat (few points left) leaves the rows undetermined: refit instead.
    if np.linalg.det(G) <= 1e-12 * np.trace(G) ** 3:
        return None, 1.0
    M = np.linalg.solve(G, Sc @ xc).T                           # (2, 3) = s [i; j]
    ni, nj = np.sqrt(np.sum(M * M, axis=1))
    if ni < 1e-12 or nj < 1e-12:
        return None, 1.0
    i, j = M[0] / ni, M[1] / nj
    k = [i[1] * j[2] - i[2] * j[1], i[2] * j[0] - i[0] * j[2], i[0] * j[1] - i[1] * j[0]]
    return _nearest_rotation(np.stack([i, j, k])[None])[0], 0.5 * (ni + nj)
