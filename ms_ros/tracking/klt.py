"""Pyramidal Lucas-Kanade feature tracker with persistent ids (plain class, OpenCV, no rclpy)."""
import cv2
import numpy as np

from msg_conversions.clouds import FEATURE_DTYPE

# Ids are uint32 on the wire; a tracker would need 4e9 new features to wrap.
_MAX_ID = np.iinfo(np.uint32).max


class KLTTracker:
    """Track corners frame to frame and hand out (id, u, v, sigma) per feature.

    Bouguet's pyramidal Lucas-Kanade (cv2.calcOpticalFlowPyrLK) forward and
    backward; a track survives when the backward flow returns within
    `fb_threshold` pixels of where it started (Kalal et al. 2010). Shi-Tomasi
    corners (cv2.goodFeaturesToTrack) refill the set, away from existing
    tracks, when it falls below `min_features`. Ids are never reused in the
    tracker's lifetime, so a lost feature that is found again is a new track.
    """

    def __init__(self, max_features=300, min_features=None, quality_level=0.01,
                 min_distance=8.0, block_size=7, win_size=21, max_level=3,
                 fb_threshold=1.0, sigma_floor=0.1, sigma_smoothing=0.3,
                 max_iterations=20, epsilon=0.03, border=2):
        self.max_features = int(max_features)
        self.min_features = int(0.8 * self.max_features if min_features is None else min_features)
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
        self._next_id = 0
        self.reset()

    def reset(self):
        """Forget every track (ids keep counting up, so none is ever reused)."""
        self._prev = None
        self._shape = None
        self._pts = np.empty((0, 2), np.float32)
        self._ids = np.empty(0, np.uint32)
        self._sigma = np.empty(0, np.float32)
        self.n_lost_ = 0
        self.n_detected_ = 0

    @property
    def n_features(self):
        return int(self._ids.size)

    def _track(self, pyr):
        """Forward-backward LK from the previous frame to this one; returns the survivors."""
        win = (self.win_size, self.win_size)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.max_iterations, self.epsilon)
        p0 = self._pts.reshape(-1, 1, 2)
        p1, st1, err1 = cv2.calcOpticalFlowPyrLK(
            self._prev, pyr, p0, None, winSize=win, maxLevel=self.max_level, criteria=crit)
        # Start the backward pass at the origin: most tracks barely move, so it converges fast.
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(
            pyr, self._prev, p1, p0.copy(), winSize=win, maxLevel=self.max_level, criteria=crit,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        p1 = p1.reshape(-1, 2)
        fb = np.linalg.norm(p0r.reshape(-1, 2) - self._pts, axis=1)
        h, w = self._shape
        b = self.border
        ok = ((st1.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb_threshold)
              & (p1[:, 0] >= b) & (p1[:, 1] >= b) & (p1[:, 0] <= w - 1 - b) & (p1[:, 1] <= h - 1 - b))
        # Half the round-trip error estimates one leg's error; the LK residual (mean absolute
        # grey-level difference in the window) adds texture-dependent noise, ~1 px per 50 levels.
        inst = np.sqrt((0.5 * fb) ** 2 + (err1.ravel() / 50.0) ** 2)
        a = self.sigma_smoothing
        sigma = (1.0 - a) * self._sigma + a * inst
        self.n_lost_ = int(np.count_nonzero(~ok))
        return p1[ok], self._ids[ok], np.maximum(sigma[ok], self.sigma_floor).astype(np.float32)

    def _detect(self, gray, pts):
        """New Shi-Tomasi corners at least min_distance from every existing track."""
        want = self.max_features - pts.shape[0]
        if want <= 0:
            return np.empty((0, 2), np.float32)
        mask = np.full(gray.shape, 255, np.uint8)
        r = max(1, int(round(self.min_distance)))
        for u, v in np.round(pts).astype(np.int32):
            cv2.circle(mask, (int(u), int(v)), r, 0, -1)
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
        pyr = gray
        if self._prev is not None and self._pts.shape[0]:
            pts, ids, sigma = self._track(pyr)
        else:
            pts, ids, sigma = self._pts, self._ids, self._sigma
        self.n_detected_ = 0
        if pts.shape[0] < self.min_features:
            new = self._detect(gray, pts)
            n = new.shape[0]
            if self._next_id + n > _MAX_ID:
                raise OverflowError('KLTTracker ran out of uint32 feature ids')
            pts = np.concatenate([pts, new.astype(np.float32)])
            ids = np.concatenate([ids, np.arange(self._next_id, self._next_id + n, dtype=np.uint32)])
            sigma = np.concatenate([sigma, np.full(n, max(self.sigma_floor, 0.5), np.float32)])
            self._next_id += n
            self.n_detected_ = n
        self._prev, self._pts, self._ids, self._sigma = pyr, pts, ids, sigma
        out = np.empty(ids.size, FEATURE_DTYPE)
        out['id'] = ids
        out['u'] = pts[:, 0]
        out['v'] = pts[:, 1]
        out['sigma'] = sigma
        return out
