"""Sliding window of the last F frames of feature tracks (the W of Costeira & Kanade 1998, eq. 1, over time).

Frames arrive one at a time as (ids, u, v, sigma, stamp); features come and go.
Columns are feature ids, rows a ring buffer of fixed capacity F; every update is
vectorised (ids mapped to columns with searchsorted, dead columns compacted
with one boolean index), so the cost per frame does not depend on Python loops
over features.
"""
from dataclasses import dataclass, field

import numpy as np

DROP_KINDS = ('duplicate_stamp', 'nonfinite', 'duplicate_id', 'empty', 'reset', 'id_restart')
# A restarted tracker hands out its ids again from 0: old ids now name other points. Seen as most
# of a frame's ids either unknown to the window yet not above the highest id held (a tracker that
# counts up never does that), or far from where the window last saw them, against the recent motion.
RESTART_FRACTION = 0.5
RESTART_MIN_POINTS = 5
RESTART_JUMP_PX = 20.0
RESTART_JUMP_FACTOR = 5.0
# A jump is allowed to grow with the time since a track was last seen up to this many frame
# periods: a tracker restarted after a long pause still shows as points far from their place.
RESTART_MAX_PERIODS = 10.0


@dataclass
class FrameCheck:
    """What push() kept of one frame and what it dropped, per kind of problem."""

    accepted: bool
    ids: np.ndarray
    u: np.ndarray
    v: np.ndarray
    sigma: np.ndarray
    stamp: int
    dropped: dict = field(default_factory=dict)


def clean_frame(ids, u, v, sigma=None):
    """Drop non-finite coordinates and every copy of a repeated id; returns (ids, u, v, sigma, counts)."""
    ids = np.asarray(ids).astype(np.int64, copy=False).ravel()
    u = np.asarray(u, dtype=float).ravel()
    v = np.asarray(v, dtype=float).ravel()
    if sigma is None:
        sigma = np.full(ids.shape, np.nan)
    sigma = np.asarray(sigma, dtype=float).ravel()
    if not (ids.shape == u.shape == v.shape == sigma.shape):
        raise ValueError(f'ids, u, v, sigma differ in length: {ids.size}, {u.size}, {v.size}, {sigma.size}')
    finite = np.isfinite(u) & np.isfinite(v)
    counts = {'nonfinite': int(np.count_nonzero(~finite))}
    # A repeated id cannot be told apart from its twin: drop all of its copies.
    _, inverse, mult = np.unique(ids, return_inverse=True, return_counts=True)
    unique = mult[inverse] == 1
    counts['duplicate_id'] = int(np.count_nonzero(~unique & finite))
    keep = finite & unique
    # Invalid or missing sigma falls back to NaN (= unknown), it does not drop the point.
    s = sigma[keep]
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    return ids[keep], u[keep], v[keep], s, counts


class SlidingWindow:
    """The last F frames of feature tracks: X (n, N, 2) with NaN where unobserved, ids (N,), sigma (N,)."""

    def __init__(self, F=30, initial_capacity=256):
        if int(F) < 1:
            raise ValueError(f'window F must be >= 1, got {F}')
        self.F = int(F)
        self._initial_capacity = int(max(1, initial_capacity))
        self.dropped = {k: 0 for k in DROP_KINDS}
        self.reset()

    def reset(self):
        """Forget every frame (drop counters are kept)."""
        self._data = np.full((self.F, self._initial_capacity, 2), np.nan)
        self._col_ids = np.zeros(0, dtype=np.int64)      # id of each used column
        self._order = np.zeros(0, dtype=np.intp)         # argsort of _col_ids
        self._sigma = np.full(self._initial_capacity, np.nan)
        self._stamps = np.zeros(self.F, dtype=np.int64)
        self._head = -1      # ring slot of the newest frame
        self._fill = 0
        self._newest = None
        self._max_id = -1    # highest id pushed since the reset

    # -- state ---------------------------------------------------------
    @property
    def fill(self):
        """Number of frames held (<= F)."""
        return self._fill

    @property
    def n_features(self):
        return self._col_ids.size

    @property
    def last_stamp(self):
        return int(self._stamps[self._head]) if self._fill else None

    @property
    def newest(self):
        """The newest accepted frame as FrameCheck (cleaned ids, u, v, sigma, stamp), or None."""
        return self._newest

    # -- update ----------------------------------------------------------
    def push(self, ids, u, v, sigma=None, stamp=0, check_restart=True):
        """Add one frame; returns a FrameCheck saying whether it was kept and what was dropped.

        A stamp older than the newest frame (a looped bag) resets the window first, and so
        do feature ids that start again (a restarted tracker, see ids_restarted, unless
        check_restart is False: a window fed frames another window has checked); the same
        stamp again is dropped as a duplicate.
        """
        stamp = int(stamp)
        if self._fill and stamp == self.last_stamp:
            self.dropped['duplicate_stamp'] += 1
            return FrameCheck(False, np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0), stamp,
                              {'duplicate_stamp': 1})
        ids, u, v, sigma, counts = clean_frame(ids, u, v, sigma)
        for kind, n in counts.items():
            self.dropped[kind] += n
        if ids.size == 0:
            self.dropped['empty'] += 1
            counts['empty'] = 1
            return FrameCheck(False, ids, u, v, sigma, stamp, counts)
        if self._fill and stamp < self.last_stamp:
            self.dropped['reset'] += 1
            counts['reset'] = 1
            self.reset()
        elif check_restart and self._fill and self.ids_restarted(ids, u, v, stamp):
            self.dropped['reset'] += 1
            self.dropped['id_restart'] += 1
            counts['reset'] = counts['id_restart'] = 1
            self.reset()
        self._max_id = max(self._max_id, int(ids.max()))
        self._head = (self._head + 1) % self.F
        self._fill = min(self._fill + 1, self.F)
        self._stamps[self._head] = stamp
        self._data[self._head] = np.nan
        cols = self._columns_for(ids)
        self._data[self._head, cols, 0] = u
        self._data[self._head, cols, 1] = v
        known = np.isfinite(sigma)
        self._sigma[cols[known]] = sigma[known]
        self._compact()
        self._newest = FrameCheck(True, ids, u, v, sigma, stamp, counts)
        return self._newest

    def _find(self, ids):
        """(found, column) of each id among the used columns (column meaningless where not found)."""
        if not self._col_ids.size:
            return np.zeros(ids.shape, bool), np.zeros(ids.shape, np.intp)
        pos = np.minimum(np.searchsorted(self._col_ids, ids, sorter=self._order), self._col_ids.size - 1)
        cols = self._order[pos]
        return self._col_ids[cols] == ids, cols

    def ids_restarted(self, ids, u, v, stamp=None):
        """Whether this (cleaned) frame's ids look handed out anew by a restarted tracker.

        A track's jump is judged against the time since the window last saw it, counted in
        the window's frame periods when stamp is given: frames the segmenter dropped (it fell
        behind) or the tracker skipped leave the points that much further on, which is motion,
        not new ids (occlusion seed 28 at real time restarted its window on such a gap).
        """
        if ids.size < RESTART_MIN_POINTS:
            return False
        found, cols = self._find(ids)
        reused = ~found & (ids <= self._max_id)
        c = cols[found]
        rows = self._chronological()
        hist = self._data[rows][:, c]                        # (fill, n_found, 2), oldest first
        seen = np.isfinite(hist[:, :, 0])
        back = np.argmax(seen[::-1], axis=0)                 # frames since last seen, minus one
        last = hist[self._fill - 1 - back, np.arange(c.size)]
        step = np.hypot(u[found] - last[:, 0], v[found] - last[:, 1])
        elapsed = back + 1.0                                 # in frame periods
        scale = 0.0
        if self._fill >= 2:
            stamps = self._stamps[rows]
            period = self.frame_period()
            last_gap = 1.0
            if stamp is not None and period:
                since = (int(stamp) - stamps[self._fill - 1 - back]) / period
                elapsed = np.maximum(elapsed, np.minimum(since, RESTART_MAX_PERIODS))
                last_gap = max(1.0, (stamps[-1] - stamps[-2]) / period)
            both = seen[-1] & seen[-2]
            if both.any():
                scale = float(np.median(np.hypot(*(hist[-1, both] - hist[-2, both]).T))) / last_gap
        jumped = step > max(RESTART_JUMP_PX, RESTART_JUMP_FACTOR * scale) * elapsed
        suspicious = np.count_nonzero(reused) + np.count_nonzero(jumped)
        return suspicious >= max(RESTART_MIN_POINTS, RESTART_FRACTION * ids.size)

    def _columns_for(self, ids):
        """Column of each id, adding columns (and capacity) for ids not seen yet."""
        pos = np.searchsorted(self._col_ids, ids, sorter=self._order)
        pos_c = np.minimum(pos, max(self._col_ids.size - 1, 0))
        found = np.zeros(ids.shape, bool)
        if self._col_ids.size:
            found = self._col_ids[self._order[pos_c]] == ids
        new_ids = ids[~found]
        n_old = self._col_ids.size
        cols = np.empty(ids.size, dtype=np.intp)
        cols[found] = self._order[pos_c[found]]
        cols[~found] = np.arange(n_old, n_old + new_ids.size)
        if new_ids.size:
            need = n_old + new_ids.size
            if need > self._data.shape[1]:
                cap = max(need, 2 * self._data.shape[1])
                grown = np.full((self.F, cap, 2), np.nan)
                grown[:, :n_old] = self._data[:, :n_old]
                self._data = grown
                sig = np.full(cap, np.nan)
                sig[:n_old] = self._sigma[:n_old]
                self._sigma = sig
            self._sigma[n_old:need] = np.nan
            self._col_ids = np.concatenate([self._col_ids, new_ids])
            self._order = np.argsort(self._col_ids, kind='stable')
        return cols

    def _compact(self):
        """Drop columns no longer observed in any held frame, so N tracks what is in view."""
        n = self._col_ids.size
        alive = np.isfinite(self._data[:, :n, 0]).any(axis=0)
        if alive.all():
            return
        keep = np.flatnonzero(alive)
        m = keep.size
        self._data[:, :m] = self._data[:, keep]
        self._data[:, m:n] = np.nan
        self._sigma[:m] = self._sigma[keep]
        self._col_ids = self._col_ids[keep]
        self._order = np.argsort(self._col_ids, kind='stable')

    # -- views -----------------------------------------------------------
    def _chronological(self):
        """Ring slots oldest -> newest."""
        return (self._head - self._fill + 1 + np.arange(self._fill)) % self.F

    @property
    def X(self):
        """(fill, N, 2) trajectories, oldest frame first, NaN where unobserved; columns in ascending id."""
        n = self._col_ids.size
        return self._data[self._chronological()][:, self._order[:n]]

    def trajectories(self, ids):
        """(fill, len(ids), 2) trajectories of the given ids, oldest frame first, NaN where unseen.

        Only those columns are copied (X copies every column).
        """
        ids = np.asarray(ids, np.int64)
        found, cols = self._find(ids)
        out = np.full((self._fill, ids.size, 2), np.nan)
        out[:, found] = self._data[:, cols[found]][self._chronological()]
        return out

    @property
    def ids(self):
        """(N,) feature ids of the columns of X, ascending."""
        return self._col_ids[self._order]

    @property
    def sigma(self):
        """(N,) latest pixel std reported for each feature (NaN = never reported)."""
        return self._sigma[:self._col_ids.size][self._order]

    def frame_period(self):
        """The stream's frame period in stamp units (median of the gaps between held frames),
        None before two frames."""
        gaps = np.diff(self.stamps)
        gaps = gaps[gaps > 0]
        return float(np.median(gaps)) if gaps.size else None

    @property
    def stamps(self):
        """(fill,) stamps of the held frames, oldest first."""
        return self._stamps[self._chronological()].copy()

    def run_lengths(self):
        """(N,) frames each feature has been seen without a gap up to the newest frame (0 = not in it)."""
        return run_lengths(self.X)


def run_lengths(X):
    """(N,) frames each trajectory of X (F, N, 2), oldest first, is seen without a gap up to the newest."""
    obs = np.isfinite(X[::-1, :, 0])          # newest first
    # argmin finds the first gap; a track seen in every frame has none.
    first_gap = np.argmin(obs, axis=0)
    return np.where(obs.all(axis=0), obs.shape[0], first_gap)
