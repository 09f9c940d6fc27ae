"""Epipolar check of a window's labels under a perspective camera.

The affine subspaces of the segmenter (Costeira & Kanade eq. 1, Vidal & Ma's affine
model) are only approximate under strong perspective: close to the camera a part of one
body can fit another body's subspace better than its own. The epipolar constraint
x_b^T F x_a = 0 of two views holds exactly for every point of one rigid body under a
pinhole camera, whatever its depth, so it tells such features apart over the window's
widest frame pairs, where the affine fit used only the span all its tracks share.

Each group's fundamental matrix per frame pair comes from OpenCV's RANSAC (robust to the
few wrong members it is meant to find); a feature's cost under a group is its Sampson
distance, in units of its tracker sigma squared, averaged over the pairs it was seen in.
A feature moves only when its own group's geometry rejects it and another group's accepts
it; a group's geometry may be degenerate (one face of a box is a plane, whose F is not
determined), so the features it rejects are tried once more against each group's F refitted
with them. The online model order asks the same geometry whether a split group is one rigid
body (WindowGeometry.one_body), which the affine misfit of a near body does not change.

F and RANSAC are OpenCV's; the Sampson distance (Hartley & Zisserman eq. 11.9) and the
group bookkeeping are written here, as no library reassigns features among several models.
"""
import cv2
import numpy as np

# Fewest points of a group seen in both frames of a pair to fit its F (8-point RANSAC).
MIN_POINTS = 15
# Sampson distance, in sigma^2 per pair, up to which a group's geometry accepts a feature
# (3 sigma of a one-equation residual).
ACCEPT = 9.0
# A rejected feature moves to a group whose cost is this many times lower than its own.
RATIO = 4.0
# Pixel threshold of RANSAC's inliers (about 3 tracker sigmas).
RANSAC_PX = 1.5
# Fewest frames between the two views of a pair: shorter baselines leave F undetermined.
MIN_BASELINE = 4
# one_body: the share of a group one F must accept, and how many times the acceptance bound
# another group's geometry must cost it for the window to tell bodies apart.
RIGID_SHARE = 0.9
POWER = 10.0


def frame_pairs(n):
    """Pairs (a, b) of window frames with wide baselines: the newest frame against the oldest
    and two intermediate ones, and the oldest against the middle."""
    b = n - 1
    pairs = {(0, b), (n // 3, b), (2 * n // 3, b), (0, n // 2)}
    return sorted((a, c) for a, c in pairs if c - a >= MIN_BASELINE)


def sampson_distance(F, x1, x2):
    """Squared Sampson distance (px^2) of correspondences x1 -> x2 (N x 2) to x2^T F x1 = 0."""
    h1 = _homogeneous(x1)
    h2 = _homogeneous(x2)
    Fx1 = h1 @ F.T
    Ftx2 = h2 @ F
    num = np.sum(h2 * Fx1, axis=1) ** 2
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return num / np.maximum(den, 1e-12)


def _homogeneous(x):
    return np.column_stack([x, np.ones(len(x))])


class WindowGeometry:
    """The epipolar tests of one window: X (n, N, 2) trajectories, NaN where unseen, and
    sigma (N,) pixel std. Each group's F per frame pair is fitted once (RANSAC) and cached
    by its member set, as the candidate labellings of one fit share most groups."""

    def __init__(self, X, sigma):
        self.X = np.asarray(X, np.float64)
        self.sigma = np.asarray(sigma, np.float64)
        self.seen = np.isfinite(self.X).all(axis=2)
        self.pairs = frame_pairs(self.X.shape[0])
        self._fits = {}

    def _fundamental(self, pair, members):
        a, b = pair
        m = members & self.seen[a] & self.seen[b]
        key = (pair, np.packbits(m).tobytes())
        if key not in self._fits:
            F = None
            if np.count_nonzero(m) >= MIN_POINTS:
                F, _ = cv2.findFundamentalMat(self.X[a, m], self.X[b, m], cv2.FM_RANSAC,
                                              RANSAC_PX, 0.999, 2000)
            self._fits[key] = F if F is not None and F.shape == (3, 3) else None
        return self._fits[key]

    def costs(self, member_sets):
        """(G, N) mean Sampson distance / sigma^2 of every track under each member set's geometry,
        over the pairs where every set can fit its F; NaN for a track seen in no such pair."""
        return self._mean_costs(lambda pair: [self._fundamental(pair, m) for m in member_sets],
                                len(member_sets))

    def _mean_costs(self, fits, G):
        """(G, N) mean over the frame pairs of every track's Sampson distance / sigma^2 under the
        G fundamental matrices fits(pair) gives (a pair counts only where none is None)."""
        cost = np.zeros((G, self.X.shape[1]))
        count = np.zeros(self.X.shape[1])
        for pair in self.pairs:
            Fs = fits(pair)
            if any(F is None for F in Fs):
                continue
            a, b = pair
            both = self.seen[a] & self.seen[b]
            for j, F in enumerate(Fs):
                cost[j, both] += sampson_distance(F, self.X[a, both], self.X[b, both])
            count += both
        with np.errstate(invalid='ignore', divide='ignore'):
            return cost / (count * self.sigma ** 2)[None, :]

    def accepted_share(self, labels):
        """Share of the labelled tracks (seen in a pair every group can fit) that their own
        group's geometry accepts: how nearly each group of `labels` is one rigid body."""
        labels = np.asarray(labels)
        objs = np.unique(labels[labels >= 0])
        if objs.size == 0:
            return 0.0
        cost = self.costs([labels == o for o in objs])
        own = cost[np.searchsorted(objs, labels[labels >= 0]), np.flatnonzero(labels >= 0)]
        seen = np.isfinite(own)
        return float(np.mean(own[seen] <= ACCEPT)) if seen.any() else 0.0

    def reassign(self, labels, rounds=3):
        """Labels (-1 = none, kept) with the features their group's geometry rejects moved to the
        group that accepts them (module docstring)."""
        labels = np.asarray(labels).copy()
        for _ in range(rounds):
            objs = np.unique(labels[labels >= 0])
            if objs.size < 2:
                break
            cost = self.costs([labels == o for o in objs])
            own_row = np.searchsorted(objs, np.maximum(labels, objs[0]))
            own = np.where(labels >= 0, cost[own_row, np.arange(labels.size)], np.nan)
            rejected = (labels >= 0) & (own > ACCEPT)      # (NaN compares False: unseen stays)
            if not rejected.any():
                break
            new = labels.copy()
            _move(new, rejected, cost, own, objs, labels)
            # Left over: a group's F may be undetermined (a plane); refit each with the rest.
            left = rejected & (new == labels)
            if left.any():
                _move(new, left, self.costs([(labels == o) | (left & (labels != o)) for o in objs]),
                      own, objs, labels)
            if np.array_equal(new, labels):
                break
            labels = new
        return labels

    def one_body(self, group, others):
        """True when the tracks of `group` (mask over X's columns) are one rigid body by their
        epipolar geometry: one F accepts RIGID_SHARE of them, while the test has power in this
        window (the geometry of some other group, `others`: masks, costs them POWER times the
        acceptance bound), and their motion is not a translation (below). None otherwise: over
        short spans or slow motions one F fits two bodies as well, and a group that one F does
        not explain may still be one body with broken tracks; both are left to the affine tests.
        """
        if not others:
            return None
        cost = self.costs([group] + list(others))
        seen = group & np.isfinite(cost[0])
        if np.count_nonzero(seen) < MIN_POINTS:
            return None
        if not any(np.median(c[seen]) >= POWER * ACCEPT for c in cost[1:]):
            return None
        if np.mean(cost[0, seen] <= ACCEPT) < RIGID_SHARE:
            return None                    # (two bodies, or only broken tracks: the affine tests say)
        # Bodies translating along one direction share one F (its epipole the focus of
        # expansion) however their speeds differ: a group that moves so is left to the affine tests.
        shift = self.translation_costs(group)
        return None if np.mean(shift[seen] <= ACCEPT) >= RIGID_SHARE else True

    def translation_costs(self, group):
        """(N,) as costs(), under the pure-translation geometry of `group`: F = [e]x, the
        skew-symmetric F of a body translating before one camera (Hartley & Zisserman 9.3.1),
        e fitted by least squares to the group's x_b^T [e]x x_a = e . (x_a x x_b) = 0, then
        refitted on its best 80 % so that a few wrong members do not set it."""
        return self._mean_costs(lambda pair: [self._translation(pair, group)], 1)[0]

    def _translation(self, pair, group):
        """The pure-translation F of `group` between the frames of pair, None if too few seen."""
        a, b = pair
        m = self.seen[a] & self.seen[b] & group
        if np.count_nonzero(m) < MIN_POINTS:
            return None
        x1, x2 = self.X[a, m], self.X[b, m]
        rows = np.cross(_homogeneous(x1), _homogeneous(x2))
        keep = np.ones(len(rows), bool)
        for _ in range(2):
            e = np.linalg.svd(rows[keep], full_matrices=False)[2][-1]
            F = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
            d = sampson_distance(F, x1, x2)
            keep = d <= np.percentile(d, 80)
        return F


def _move(new, which, cost, own, objs, labels):
    """Move the features `which` to the other group of lowest cost that accepts them."""
    for i in np.flatnonzero(which):
        c = np.where(objs == labels[i], np.inf, cost[:, i])
        c = np.where(np.isfinite(c), c, np.inf)
        j = int(np.argmin(c))
        if c[j] <= ACCEPT and c[j] * RATIO < own[i]:
            new[i] = objs[j]
