"""Pyramidal Lucas-Kanade feature tracker with persistent ids (plain class, OpenCV, no rclpy)."""
from dataclasses import dataclass

import cv2
import numpy as np

from msg_conversions.clouds import FEATURE_DTYPE
from ms_ros.tracking import affine_refine

# Ids are uint32 on the wire; a tracker would need 4e9 new features to wrap.
_MAX_ID = np.iinfo(np.uint32).max
# Dissimilarity 1 - ncc that noise alone leaves on a well-contrasted patch: the least baseline
# of the retirement test (affine_retire), so that a near-perfect first alignment does not make
# every later one look bad.
_DISSIMILARITY_FLOOR = 0.01
_SPOT_SHARE = 0.95


def _isolated_spots(templates):
    """Whether each template (N, G) is a spot on a flat ground: its brightest (or darkest) quarter
    of pixels holds over 95 % of its contrast energy about the median (0.98-0.99 on the
    transparent scene's spots, 0.5-0.85 on textured faces). Such a patch has no second surface
    to straddle, and the spot that passes over it for a while leaves its track right, so the
    affine retirement test spares it."""
    if templates.shape[0] == 0:
        return np.zeros(0, bool)
    energy = np.sort((templates - np.median(templates, axis=1, keepdims=True)) ** 2, axis=1)[:, ::-1]
    quarter = max(1, energy.shape[1] // 4)
    return energy[:, :quarter].sum(axis=1) > _SPOT_SHARE * np.maximum(energy.sum(axis=1), 1e-9)


@dataclass
class _AffineTracks:
    """The affine drift correction's state of each track, row for row with the tracks."""

    tmpl: np.ndarray      # (N, G) first appearances on the template grid
    warp: np.ndarray      # (N, 2, 2) current warps of those templates
    best: np.ndarray      # (N,) least dissimilarity 1 - ncc of the track's alignments so far
    strikes: np.ndarray   # (N,) alignments in a row that failed the retirement test

    @classmethod
    def new(cls, image, pts, grid):
        """Fresh state of tracks at pts: their patches of `image` (float32) as templates."""
        n = pts.shape[0]
        return cls(affine_refine.templates(image, pts, grid), np.tile(np.eye(2), (n, 1, 1)),
                   np.full(n, np.inf), np.zeros(n, np.int64))

    def take(self, rows):
        return _AffineTracks(self.tmpl[rows], self.warp[rows], self.best[rows], self.strikes[rows])

    def extend(self, other):
        return _AffineTracks(*(np.concatenate([a, b]) for a, b in
                               zip((self.tmpl, self.warp, self.best, self.strikes),
                                   (other.tmpl, other.warp, other.best, other.strikes))))


class KLTTracker:
    """Track corners frame to frame and hand out (id, u, v, sigma) per feature.

    Bouguet's pyramidal Lucas-Kanade (cv2.calcOpticalFlowPyrLK) forward and
    backward; a track survives when the backward flow returns within
    `fb_threshold` pixels of where it started (Kalal et al. 2010). Shi-Tomasi
    corners (cv2.goodFeaturesToTrack) refill the set, away from existing
    tracks, when it falls below `min_features`. Ids are never reused in the
    tracker's lifetime, so a lost feature that is found again is a new track.

    Purity checks retire a track whose surface point may have changed, so that
    one id never follows two objects: feature monitoring (Shi & Tomasi 1994,
    section 5) as the normalised cross-correlation of the `ncc_patch` square
    patch against its appearance when last verified, at most `ncc_refresh`
    frames ago (an occluder sliding over the point, a second spot crossing it,
    or a corner that was a coincidence of two surfaces all change the patch);
    and tracks closer than `merge_distance` pixels, which cannot both be right,
    are both dropped. 0 turns either check off. The Lucas-Kanade window is 15
    pixels rather than OpenCV's 21: a smaller window near an occluding edge or
    between transparent spots is less often dominated by the other surface; a
    track that fails the appearance check gets a second try in a `retry_win_size`
    window before it is retired.

    Drift: translation-only LK follows a turning surface's gradient-weighted
    centre, not the point, by the same small amount every frame (0.15-0.3 px per
    10 frames on the synthetic boxes). With `affine_patch` > 0 every track is
    registered every `affine_every` frames to its first appearance (an `affine_patch` square)
    under an affine warp (Shi & Tomasi 1994; affine_refine.py), which removes it;
    an alignment that fails (correlation below `affine_ncc`, or a shift beyond
    `affine_max_shift` px from LK's answer) keeps LK's position for that frame.
    A track whose alignment's dissimilarity (1 - correlation) exceeds
    `affine_retire` times its best so far (at least 0.01), `affine_retire_after`
    alignments in a row, is retired (Shi & Tomasi's feature monitoring, on the
    affine residual; isolated spots on a flat ground are spared): its patch
    straddles two surfaces, mostly an object's edge against what lies behind,
    and LK slides it along that edge (0.3-2 px over 60 frames on the thin rod of
    planar-linear, where such tracks were 40 of 97 and turned it 4-5 deg short).
    """

    def __init__(self, max_features=300, min_features=None, quality_level=0.01,
                 min_distance=8.0, block_size=7, win_size=15, max_level=3,
                 fb_threshold=1.0, sigma_floor=0.1, sigma_smoothing=0.3,
                 max_iterations=20, epsilon=0.03, border=2,
                 ncc_threshold=0.8, ncc_patch=11, ncc_refresh=10, merge_distance=0.0,
                 retry_win_size=7, affine_patch=15, affine_ncc=0.85, affine_iterations=2,
                 affine_max_shift=1.0, affine_every=2, affine_retire=3.0, affine_retire_after=3):
        self.max_features = int(max_features)
        # Refill in small batches: a batch of a fifth of the features at once makes most tracks of
        # the window young together, and the segmenter's window (the span most tracks cover)
        # falls to a few frames, too short to tell similar motions apart.
        self.min_features = int(0.95 * self.max_features if min_features is None else min_features)
        self.quality_level = float(quality_level)
        self.min_distance = float(min_distance)
        self.block_size = int(block_size)
        self.win_size = int(win_size)
        self.max_level = int(max_level)
        self.fb_threshold = float(fb_threshold)
        self.sigma_floor = float(sigma_floor)
        self.sigma_smoothing = float(sigma_smoothing)
        self.max_iterations = int(max_iterations)
        self.epsilon = float(epsilon)
        self.border = float(border)
        self.ncc_threshold = float(ncc_threshold)
        self.ncc_patch = int(ncc_patch)
        self.ncc_refresh = int(ncc_refresh)
        self.merge_distance = float(merge_distance)
        self.retry_win_size = int(retry_win_size)
        self.affine_patch = int(affine_patch)
        self.affine_ncc = float(affine_ncc)
        self.affine_iterations = int(affine_iterations)
        self.affine_max_shift = float(affine_max_shift)
        self.affine_every = int(affine_every)
        self.affine_retire = float(affine_retire)
        self.affine_retire_after = int(affine_retire_after)
        self._frame_count = 0
        self._next_id = 0
        self.reset()

    def reset(self):
        """Forget every track (ids keep counting up, so none is ever reused)."""
        self._prev = None
        self._shape = None
        self._pts = np.empty((0, 2), np.float32)
        self._ids = np.empty(0, np.uint32)
        self._sigma = np.empty(0, np.float32)
        self._ref = None  # (N, P*P) reference patches, sized lazily (ncc_patch may change)
        self._age = np.empty(0, np.int64)
        self._affine = None  # _AffineTracks of the drift correction, lazily sized
        self.n_lost_ = 0
        self.n_dissimilar_ = 0
        self.n_merged_ = 0
        self.n_retired_ = 0
        self.n_detected_ = 0

    @property
    def n_features(self):
        return int(self._ids.size)

    def _patches(self, gray, pts):
        """Zero-mean, unit-norm (N, P*P) patches around sub-pixel pts: one remap for all of them."""
        p = self.ncc_patch
        n = pts.shape[0]
        if n == 0:
            return np.empty((0, p * p), np.float32)
        g = np.arange(p, dtype=np.float32) - 0.5 * (p - 1)
        mx = np.broadcast_to(pts[:, 0, None, None] + g[None, None, :], (n, p, p))
        my = np.broadcast_to(pts[:, 1, None, None] + g[None, :, None], (n, p, p))
        a = cv2.remap(gray, np.ascontiguousarray(mx).reshape(n * p, p),
                      np.ascontiguousarray(my).reshape(n * p, p), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE)
        a = a.reshape(n, p * p).astype(np.float32)
        a -= a.mean(axis=1, keepdims=True)
        # A flat patch has no appearance to check: its NCC is 0 and it fails any positive threshold.
        a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-3)
        return a

    def _lk(self, gray, p0, win_size):
        """Forward-backward LK of p0 (N, 2) into gray: (p1, valid, round-trip error, residual)."""
        win = (win_size, win_size)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.max_iterations, self.epsilon)
        q0 = np.ascontiguousarray(p0, np.float32).reshape(-1, 1, 2)
        p1, st1, err1 = cv2.calcOpticalFlowPyrLK(
            self._prev, gray, q0, None, winSize=win, maxLevel=self.max_level, criteria=crit)
        # Start the backward pass at the origin: most tracks barely move, so it converges fast.
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(
            gray, self._prev, p1, q0.copy(), winSize=win, maxLevel=self.max_level, criteria=crit,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        p1 = p1.reshape(-1, 2)
        fb = np.linalg.norm(p0r.reshape(-1, 2) - q0.reshape(-1, 2), axis=1)
        h, w = self._shape
        b = self.border
        ok = ((st1.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb_threshold)
              & (p1[:, 0] >= b) & (p1[:, 1] >= b) & (p1[:, 0] <= w - 1 - b) & (p1[:, 1] <= h - 1 - b))
        return p1, ok, fb, err1.ravel()

    def _similar(self, gray, p1, ref):
        """NCC test of the patches at p1 against their references: (passes, current patches)."""
        cur = self._patches(gray, p1)
        return np.einsum('ij,ij->i', cur, ref) >= self.ncc_threshold, cur

    def _track(self, gray):
        """Forward-backward LK from the previous frame to this one, then the purity checks."""
        p1, ok, fb, err1 = self._lk(gray, self._pts, self.win_size)
        age = self._age + 1
        ref = self._ref
        checked = np.zeros(ok.shape, bool)
        cur = np.empty_like(ref)
        if self.ncc_threshold > 0 and np.any(ok):
            idx = np.flatnonzero(ok)
            checked[idx], cur[idx] = self._similar(gray, p1[idx], ref[idx])
        else:
            checked = ok.copy()
        # Second chance in a small window for the tracks LK kept but the appearance check
        # refused: near a second surface (a spot crossing another, an occluding edge) the big
        # window's solution is pulled towards the other texture although the point is still
        # there. (A track LK itself lost is not retried: its round trip already disagreed.)
        retry = np.flatnonzero(ok & ~checked)
        if self.retry_win_size > 0 and self.ncc_threshold > 0 and retry.size:
            q1, qok, qfb, qerr = self._lk(gray, self._pts[retry], self.retry_win_size)
            if np.any(qok):
                qi = np.flatnonzero(qok)
                qok[qi], qcur = self._similar(gray, q1[qi], ref[retry[qi]])
                cur[retry[qi]] = qcur
            good = retry[qok]
            p1[good], fb[good], err1[good] = q1[qok], qfb[qok], qerr[qok]
            checked[good] = True
        n_lk = int(np.count_nonzero(ok))
        if self.ncc_threshold > 0:
            # Renew the reference of verified tracks every ncc_refresh frames: slow, smooth
            # appearance change (rotation, foreshortening) passes, a new surface does not.
            renew = checked & (age % max(self.ncc_refresh, 1) == 0)
            # In place: the caller keeps only ref[ok], a new array.
            ref[renew] = cur[renew]
            ok &= checked
        self.n_dissimilar_ = n_lk - int(np.count_nonzero(ok))
        n_checked = int(np.count_nonzero(ok))
        if self.merge_distance > 0 and n_checked > 1:
            from scipy.spatial import cKDTree   # only with merge_distance on: a slow import
            idx = np.flatnonzero(ok)
            pairs = cKDTree(p1[idx]).query_pairs(self.merge_distance, output_type='ndarray')
            ok[idx[pairs.ravel()]] = False
        self.n_merged_ = n_checked - int(np.count_nonzero(ok))
        # Half the round-trip error estimates one leg's error; the LK residual (mean absolute
        # grey-level difference in the window) adds texture-dependent noise, ~1 px per 50 levels.
        inst = np.sqrt((0.5 * fb[ok]) ** 2 + (err1[ok] / 50.0) ** 2)
        a = self.sigma_smoothing
        sigma = (1.0 - a) * self._sigma[ok] + a * inst
        self.n_lost_ = int(np.count_nonzero(~ok))
        return (p1[ok], self._ids[ok], np.maximum(sigma, self.sigma_floor).astype(np.float32),
                ref[ok], age[ok], np.flatnonzero(ok))

    def _correct_drift(self, img, pts, ids, state, grid):
        """Tracks registered to their first appearance under an affine warp (affine_refine).

        img: the frame as float32; state: the tracks' _AffineTracks, updated in place. One
        track in `affine_every` is aligned per frame (by id, in turn): drift grows by a few
        hundredths of a pixel per frame, so every other frame keeps it as small at half the
        cost. A track whose alignment fails (affine_ncc, affine_max_shift) keeps the LK
        position and tries again from the same template; one whose warp has stretched far from
        a similarity of its start takes its current appearance as the new template. Returns
        (pts, keep), keep False for the tracks to retire (affine_retire).
        """
        self._frame_count += 1
        keep = np.ones(pts.shape[0], bool)
        turn = np.flatnonzero((ids.astype(np.int64) + self._frame_count) % max(self.affine_every, 1) == 0)
        if turn.size == 0:
            return pts, keep
        p, A, ncc = affine_refine.align(img, state.tmpl[turn], pts[turn], state.warp[turn], grid,
                                        iterations=self.affine_iterations, max_shift=self.affine_max_shift)
        sv = np.linalg.svd(A, compute_uv=False)
        similar = (sv[:, 0] < 1.5) & (sv[:, 1] > 0.67)
        good = (ncc >= self.affine_ncc) & similar
        # Shi & Tomasi's monitoring (1994, section 5): a patch that no affine warp of its first
        # appearance explains any more straddles two surfaces (an object's edge against the
        # background, an occluder), and its LK track slides along the edge. Judged against the
        # track's own best alignment, as image noise alone leaves a faint patch (a transparent
        # spot on black) less correlated than a contrasted one; and only after
        # affine_retire_after failures in a row, as a spot passing over a surface (transparent
        # objects) changes its patch for a few frames and leaves its track right.
        dissimilarity = 1.0 - ncc
        best, strikes = state.best, state.strikes
        if self.affine_retire > 0:
            worse = similar & (dissimilarity > self.affine_retire * np.maximum(best[turn], _DISSIMILARITY_FLOOR))
            if np.any(worse):      # (the spot test only where it matters: it sorts each patch)
                worse[worse] = ~_isolated_spots(state.tmpl[turn[worse]])
            strikes[turn] = np.where(worse, strikes[turn] + 1, 0)
            keep[turn[strikes[turn] >= max(self.affine_retire_after, 1)]] = False
        measured = similar & (ncc > -1.0)
        best[turn[measured]] = np.minimum(best[turn[measured]], dissimilarity[measured])
        out = pts.copy()
        out[turn[good]] = p[good].astype(np.float32)
        state.warp[turn[good]] = A[good]
        renew = turn[~similar]
        if renew.size:
            state.warp[renew] = np.eye(2)
            best[renew] = np.inf
            strikes[renew] = 0
            state.tmpl[renew] = affine_refine.templates(img, out[renew], grid)
        return out, keep

    def _detect(self, gray, pts):
        """New Shi-Tomasi corners at least min_distance from every existing track."""
        want = self.max_features - pts.shape[0]
        if want <= 0:
            return np.empty((0, 2), np.float32)
        h, w = gray.shape
        r = max(1, int(round(self.min_distance)))
        # Discs around the tracks by dilating their pixels (no per-feature drawing).
        taken = np.zeros(gray.shape, np.uint8)
        ij = np.round(pts).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
        taken[ij[inside, 1], ij[inside, 0]] = 255
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        mask = cv2.bitwise_not(cv2.dilate(taken, disc))
        b = int(np.ceil(self.border))
        if b > 0:
            mask[:b, :] = 0
            mask[-b:, :] = 0
            mask[:, :b] = 0
            mask[:, -b:] = 0
        new = cv2.goodFeaturesToTrack(gray, want, self.quality_level, self.min_distance,
                                      mask=mask, blockSize=self.block_size)
        return np.empty((0, 2), np.float32) if new is None else new.reshape(-1, 2)

    def step(self, gray):
        """Track into the next frame (uint8 (H, W)); returns a FEATURE_DTYPE array of live features."""
        gray = np.ascontiguousarray(gray)
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError(f'KLTTracker.step needs a uint8 (H, W) image, got {gray.dtype} {gray.shape}')
        if gray.shape != self._shape:
            self.reset()
            self._shape = gray.shape
        if self._prev is not None and np.array_equal(gray, self._prev):
            # A repeated frame (a duplicated message, a driver that resends) shows no motion:
            # the tracks stand as they are, and no check counts it as new evidence.
            return self._features(self._ids, self._pts, self._sigma)
        if self._ref is None or self._ref.shape[1] != self.ncc_patch ** 2:
            # First frame, or ncc_patch changed at runtime: verify against this frame from now on.
            self._ref = self._patches(gray if self._prev is None else self._prev, self._pts)
        self.n_lost_ = self.n_dissimilar_ = self.n_merged_ = self.n_retired_ = 0
        affine = self.affine_patch > 0
        grid = img = None
        if affine:
            grid = affine_refine.template_grid(self.affine_patch)
            img = gray.astype(np.float32)
            if self._affine is None or self._affine.tmpl.shape[1] != grid.shape[0]:
                # First frame, affine_patch changed, or turned back on: templates from the frame
                # the points are in.
                src = img if self._prev is None else self._prev.astype(np.float32)
                self._affine = _AffineTracks.new(src, self._pts, grid)
        else:
            self._affine = None      # not kept up to date while off
        if self._prev is not None and self._pts.shape[0]:
            pts, ids, sigma, ref, age, kept = self._track(gray)
            if affine:
                state = self._affine.take(kept)
                pts, keep = self._correct_drift(img, pts, ids, state, grid)
                self.n_retired_ = int(np.count_nonzero(~keep))
                pts, ids, sigma, ref, age = pts[keep], ids[keep], sigma[keep], ref[keep], age[keep]
                state = state.take(keep)
        else:
            pts, ids, sigma, ref, age = self._pts, self._ids, self._sigma, self._ref, self._age
            state = self._affine
        self.n_detected_ = 0
        if pts.shape[0] < self.min_features:
            new = self._detect(gray, pts).astype(np.float32)
            n = new.shape[0]
            if self._next_id + n > _MAX_ID:
                raise OverflowError('KLTTracker ran out of uint32 feature ids')
            pts = np.concatenate([pts, new])
            ids = np.concatenate([ids, np.arange(self._next_id, self._next_id + n, dtype=np.uint32)])
            sigma = np.concatenate([sigma, np.full(n, max(self.sigma_floor, 0.5), np.float32)])
            ref = np.concatenate([ref, self._patches(gray, new)])
            age = np.concatenate([age, np.zeros(n, np.int64)])
            if affine:
                state = state.extend(_AffineTracks.new(img, new, grid))
            self._next_id += n
            self.n_detected_ = n
        self._prev, self._pts, self._ids, self._sigma = gray, pts, ids, sigma
        self._ref, self._age = ref, age
        if affine:
            self._affine = state
        return self._features(ids, pts, sigma)

    @staticmethod
    def _features(ids, pts, sigma):
        out = np.empty(ids.size, FEATURE_DTYPE)
        out['id'] = ids
        out['u'] = pts[:, 0]
        out['v'] = pts[:, 1]
        out['sigma'] = sigma
        return out
