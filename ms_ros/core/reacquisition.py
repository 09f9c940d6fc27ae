"""Labels of tracks the tracker just lost, for the corners it re-detects where they went.

A KLT tracker that loses a feature (two dots crossing, blur, a failed affine check) mostly
re-detects a corner on the same surface point within a frame or two, under a new id. Such a
feature is too young for the subspace test, and where objects overlap in the image (the
transparent clouds of Costeira-Kanade section 6.1) its image neighbours say nothing about its
object either. Measured on the transparent image bags: 50-56 % of new corners lie within 2 px
of where a track lost in the last 3 frames would be, and 96-97 % of those lie on the lost
track's object (occlusion bags: 12-14 % and 73-83 %, hence a prior, not a verdict). Dots
that cross stay lost for a few frames: with lost tracks remembered for 6 frames and a 6 px
radius, young features of the transparent image bags went from 56-66 % to 19-23 % wrong.

LostTrackMemory keeps, for `frames` frames, the last position, image velocity and label of each
lost track, and gives each new feature within `radius` px of a lost track's predicted position
that track's label, for as long as the new id lives. Written here because no tracking library
carries segmentation labels across track ids.
"""
import numpy as np


class LostTrackMemory:
    """observe(ids, u, v) at each frame before labelling, record(ids, u, v, labels) after it;
    inherited(ids) -> the label each feature took over from a lost track, -1 for none."""

    def __init__(self, radius=6.0, frames=6):
        self.radius = float(radius)
        self.frames = int(frames)
        self.reset()

    def reset(self):
        self._frame = 0
        self._prev = None                 # (ids ascending, u, v, du, dv, labels) of the last labelled frame
        self._prev_frame = None
        self._lost = np.zeros((0, 6))     # rows: u, v, du, dv, label, frame last seen
        self._inherited = {}              # new feature id -> label taken over

    def observe(self, ids, u, v):
        """A new frame (ids in any order): tracks gone since the last labelled frame join the lost
        pool; features new since then are matched to it (nearest predicted position)."""
        self._frame += 1
        if self._prev is None:
            return
        p_ids, p_u, p_v, p_du, p_dv, p_lab = self._prev
        gone = ~np.isin(p_ids, ids) & (p_lab >= 0)
        if gone.any():
            rows = np.column_stack([p_u[gone], p_v[gone], p_du[gone], p_dv[gone], p_lab[gone],
                                    np.full(int(gone.sum()), self._prev_frame, float)])
            self._lost = np.concatenate([self._lost, rows])
        self._lost = self._lost[self._frame - self._lost[:, 5] <= self.frames]
        new = np.flatnonzero(~np.isin(ids, p_ids))
        if new.size == 0 or self._lost.shape[0] == 0:
            return
        dt = self._frame - self._lost[:, 5]
        pu = self._lost[:, 0] + self._lost[:, 2] * dt
        pv = self._lost[:, 1] + self._lost[:, 3] * dt
        d2 = (u[new, None] - pu[None, :]) ** 2 + (v[new, None] - pv[None, :]) ** 2
        nearest = d2.argmin(axis=1)
        close = d2[np.arange(new.size), nearest] <= self.radius ** 2
        taken = set()
        # Nearest first, one new feature per lost track.
        for i in np.flatnonzero(close)[np.argsort(d2[close, nearest[close]])]:
            j = int(nearest[i])
            if j not in taken:
                taken.add(j)
                self._inherited[int(ids[new[i]])] = int(self._lost[j, 4])
        if taken:
            self._lost = np.delete(self._lost, sorted(taken), axis=0)

    def record(self, ids, u, v, labels):
        """The frame's published labels (ids in any order); velocities against the last frame."""
        # Kept sorted by id (trackers need not publish them so): the next frame looks them up.
        ids = np.asarray(ids, np.int64)
        order = np.argsort(ids, kind='stable')
        ids, u, v = ids[order], np.asarray(u, float)[order], np.asarray(v, float)[order]
        labels = np.asarray(labels, np.int64)[order]
        du = np.zeros(u.shape)
        dv = np.zeros(v.shape)
        if self._prev is not None and self._prev_frame == self._frame - 1 and self._prev[0].size:
            p_ids = self._prev[0]
            pos = np.minimum(np.searchsorted(p_ids, ids), p_ids.size - 1)
            seen = p_ids[pos] == ids
            du[seen] = u[seen] - self._prev[1][pos[seen]]
            dv[seen] = v[seen] - self._prev[2][pos[seen]]
        self._prev = (ids, u, v, du, dv, labels)
        self._prev_frame = self._frame
        if self._inherited:
            alive = set(np.asarray(ids).tolist())
            self._inherited = {i: lab for i, lab in self._inherited.items() if i in alive}

    def inherited(self, ids):
        """(N,) label each feature took over from a lost track, -1 where it took none."""
        if not self._inherited:
            return np.full(len(ids), -1, np.int64)
        return np.array([self._inherited.get(int(i), -1) for i in ids], np.int64)
