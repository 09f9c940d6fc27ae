"""Multibody factorization segmenter, exactly as published (Costeira & Kanade, IJCV 1998).

Section 5 of the paper: W from the trajectories, its rank from the noise model
(section 9), SVD, Q = V V^T, greedy sort of Q (4.1), block detection (4.2) and the
boundary check (4.3). Planar and linear objects (section 8) are blocks of rank 3 and 2.
"""
import numpy as np

from ms_ros.core.block_detection import BLOCK_RANKS, boundary_check, detect_blocks
from ms_ros.core.greedy_sort import energy_profile, greedy_sort
from ms_ros.core.rank import noise_energy, rank_from_singular_values
from ms_ros.core.missing import complete_low_rank
from ms_ros.core.trajectories import measurement_matrix, observed_mask, trajectories_from_W


class CosteiraKanadeSegmenter:
    """Shape interaction matrix, greedy sort and block detection (Costeira & Kanade 1998).

    n_objects: number of blocks to find, None = let the block detection decide (4.2).
    sigma: pixel std of the tracker used in the noise model when fit gets none (eq. 86).
    T: the experimental constant of the rank test (section 9, step 3). For white noise the
        residual at the true rank r is only (2F - r)(N - r) sigma^2, a fraction
        (1 - r/2F)(1 - r/N) of the bound of eq. 86; T = 0.9 keeps weak but real motion
        components that T = 1 drops (measured on the experiment of section 6.1).
    rank: fix the rank of W instead of estimating it (section 5, step 2).
    alpha: width, in sorted columns, of the band around each block limit that the
        boundary check re-examines (fig. 7); None = a quarter of the smaller adjacent block.
    min_complete_fraction: below this fraction of fully observed trajectories, W is first
        completed by a low-rank fit (an extension: the paper assumes complete data).
    """

    def __init__(self, n_objects=None, sigma=1.0, T=0.9, rank=None, alpha=None,
                 block_ranks=BLOCK_RANKS, min_complete_fraction=0.5):
        self.n_objects = n_objects
        self.sigma = sigma
        self.T = T
        self.rank = rank
        self.alpha = alpha
        self.block_ranks = block_ranks
        self.min_complete_fraction = min_complete_fraction

    def fit(self, X, sigma=None):
        """Segment trajectories X (F, N, 2); sigma an optional (N,) per-feature pixel std."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 3 or X.shape[2] != 2:
            raise ValueError(f'trajectories must have shape (F, N, 2), got {X.shape}')
        F, N, _ = X.shape
        if F < 2:
            raise ValueError(f'factorization needs at least 2 frames, got {F}')
        sigma = self.sigma if sigma is None else np.asarray(sigma, dtype=float)
        if np.ndim(sigma) and np.shape(sigma) != (N,):
            raise ValueError(f'sigma must be a scalar or have shape ({N},), got {np.shape(sigma)}')
        observed = observed_mask(X)
        complete = observed.all(axis=0)
        labels = np.full(N, -1, dtype=int)
        n_min = self.n_objects or 1
        if complete.sum() < self.min_complete_fraction * N:
            # Beyond the paper, which needs complete data: features that come and go leave
            # few complete columns, so complete W first (rank-4n fit on the observed entries).
            X, observed, complete = self._completed(X, observed, n_min)
        idx = np.flatnonzero(complete)
        if idx.size < min(self.block_ranks) * n_min:
            raise ValueError(f'only {idx.size} trajectories observed in 2 frames or more: '
                             'too few to factorize')

        W = measurement_matrix(X[:, idx])
        _, s, Vt = np.linalg.svd(W, full_matrices=False)
        self.singular_values_ = s
        self.rank_ = self._rank(s, sigma, F, complete)
        V = Vt[:self.rank_].T
        Q = V @ V.T
        Q2 = Q ** 2
        order = greedy_sort(Q2)
        Q2_sorted = Q2[np.ix_(order, order)]
        eps = energy_profile(Q2_sorted)
        bounds, ranks = detect_blocks(Q2_sorted, eps, self.rank_, self.n_objects, self.block_ranks)
        block_of_sorted = boundary_check(V[order], bounds, ranks, self._alpha(bounds))

        sub_labels = np.empty(idx.size, dtype=int)
        sub_labels[order] = block_of_sorted
        labels[idx] = sub_labels
        self._assign_partial(X, W, observed, complete, sub_labels, ranks, labels)

        self.n_objects_ = len(ranks)
        self.block_ranks_ = ranks
        self.block_bounds_ = bounds
        self.labels_ = labels
        self.complete_ = complete
        self.Q_ = Q
        self.order_ = order
        self.energy_profile_ = eps
        self.affinity_ = Q2
        return self

    def fit_predict(self, X, sigma=None):
        """fit(X, sigma).labels_"""
        return self.fit(X, sigma).labels_

    @property
    def sorted_Q_(self):
        """Q* = Q with rows and columns in greedy-sort order (figs. 11b, 13b)."""
        return self.Q_[np.ix_(self.order_, self.order_)]

    def _completed(self, X, observed, n_min):
        """X with the gaps of every trajectory seen in >= 2 frames filled by low-rank completion."""
        usable = observed.sum(axis=0) >= 2
        W = measurement_matrix(np.where(observed[:, :, None], X, np.nan)[:, usable])
        rows = np.concatenate([observed[:, usable]] * 2, axis=0)
        rank = max(self.block_ranks) * (self.n_objects or max(1, min(W.shape) // 8))
        filled = complete_low_rank(np.nan_to_num(W), rows, rank)
        X = X.copy()
        X[:, usable] = trajectories_from_W(filled)
        complete = usable.copy()
        return X, np.repeat(complete[None], X.shape[0], axis=0), complete

    def _rank(self, s, sigma, F, complete):
        """Rank of W by eq. 86, kept where blocks of rank 2-4 can add up to it."""
        lo_block, hi_block = min(self.block_ranks), max(self.block_ranks)
        hi = s.size
        if self.n_objects is not None:
            lo, hi = lo_block * self.n_objects, min(hi, hi_block * self.n_objects)
        else:
            lo = lo_block
        if self.rank is not None:
            return int(np.clip(self.rank, min(lo, hi), hi))
        sig = sigma[complete] if np.ndim(sigma) else sigma
        noise = noise_energy(sig, F, int(complete.sum()))
        return rank_from_singular_values(s, noise, self.T, lo, hi)

    def _alpha(self, bounds):
        """Band half-width of the boundary check: the parameter, else 1/4 of the smaller block."""
        sizes = np.diff(bounds)
        if self.alpha is not None:
            return int(self.alpha)
        if sizes.size < 2:
            return 0
        return int(np.ceil(0.25 * np.min(np.minimum(sizes[:-1], sizes[1:]))))

    def _assign_partial(self, X, W, observed, complete, sub_labels, ranks, labels):
        """Partly observed trajectories go to the object subspace nearest on their observed rows."""
        partial = np.flatnonzero(~complete)
        if partial.size == 0:
            return
        bases = []
        for K, r_K in enumerate(ranks):
            U, _, _ = np.linalg.svd(W[:, sub_labels == K], full_matrices=False)
            bases.append(U[:, :r_K])
        Wp = measurement_matrix(X[:, partial])
        rows_obs = np.concatenate([observed[:, partial]] * 2, axis=0)
        for col, p in enumerate(partial):
            if observed[:, p].sum() < 2:
                continue
            rows = rows_obs[:, col]
            w = Wp[rows, col]
            residuals = [np.sum((w - B[rows] @ np.linalg.lstsq(B[rows], w, rcond=None)[0]) ** 2)
                         for B in bases]
            labels[p] = int(np.argmin(residuals))
