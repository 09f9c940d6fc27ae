"""Robust shape-interaction segmentation (the default `sim` method).

The shape interaction matrix of Costeira & Kanade (1998, eq. 19: Q = V V^T) made robust as in
RSIM (Ji, Salzmann & Li, ICCV 2015): rows of the first r right singular vectors of the
per-frame-centred W normalised to unit length, affinity max(V V^T, 0)^alpha, normalised-cut
spectral clustering. One SVD serves every candidate rank r in [2n, 4n].

Model selection without ground truth (ms_ros.core.subspace):
- the rank: each candidate labelling is scored by its subspace silhouette, how much closer
  every trajectory lies to its own object's affine 3-D subspace (an affine camera's rigid
  body, eq. 3) than to any other object's; the best labelling wins;
- the number of objects (when not given): the fewest objects whose mean squared distance to
  their subspaces is within `tau` of the best fit found with up to n_max objects; one object
  when no split has a clear silhouette.
Missing data (NaN): W is completed at low rank by alternating least squares, segmented, then
each object's holes are refilled from its own rank-4 model and the scene segmented again;
scores compare trajectories on their observed entries only. Trajectories far from every
object subspace are labelled -1 (outliers), as are those seen in fewer than two frames.
"""
import numpy as np

from ms_ros.core import missing, spectral, subspace
from ms_ros.core.trajectories import measurement_matrix, observed_mask

# A trajectory needs this many observed frames to carry any motion information.
MIN_OBSERVED_FRAMES = 2
# Largest stack of float32 affinities solved in one batch (spectral.batched_normalized_top_eigenvectors).
STACK_BYTES = 8 << 20
# How much worse (K-subspaces objective) a warm start with the better silhouette may fit and
# still win over the window's own best cut (RobustSIMSegmenter._warm_start_candidate).
WARM_DISTANCE_SLACK = 1.05


class RobustSIMSegmenter:
    """Segment trajectories X (F, N, 2) into independently moving rigid objects."""

    def __init__(self, n_objects=None, alpha=3.0, rank_factors=(2, 4), d=3, n_max=4,
                 tau=4.0, min_silhouette=0.5, outlier_factor=100.0, centre=True, n_init=3,
                 completion_iter=30, n_refine=2, completion_rank_factors=(2, 4), max_dense=1000,
                 n_landmarks=800, random_state=0):
        """Store parameters (RSIM, Ji et al. 2015; model selection: ms_ros.core.subspace).

        n_objects: number of motions n (None = estimate in 1..n_max); alpha: affinity power;
        rank_factors: candidate ranks r scanned from rank_factors[0]*n to rank_factors[1]*n;
        d: affine dimension of one object's trajectory subspace (3 for an affine camera);
        tau: n estimated as the fewest objects whose mean squared distance to their subspaces is
        within tau times the smallest one found for 2..n_max objects; min_silhouette: below this
        best subspace silhouette the scene is one object (n estimated only);
        outlier_factor: RMS distance to every subspace above this multiple of the median own
        distance labels a trajectory -1; centre: subtract the per-frame mean before the SVD;
        n_init: k-means restarts; completion_iter: ALS iterations for missing data; n_refine:
        rounds of per-object completion, re-segmentation and reassignment when data are
        missing; completion_rank_factors: ranks (times n) of the first global completions tried;
        max_dense: above this many trajectories the spectral embedding is computed on
        n_landmarks random ones and extended to the rest (Nystrom; None = always exact).
        """
        self.n_objects = n_objects
        self.alpha = alpha
        self.rank_factors = rank_factors
        self.d = d
        self.n_max = n_max
        self.tau = tau
        self.min_silhouette = min_silhouette
        self.outlier_factor = outlier_factor
        self.centre = centre
        self.n_init = n_init
        self.completion_iter = completion_iter
        self.n_refine = n_refine
        self.completion_rank_factors = completion_rank_factors
        self.max_dense = max_dense
        self.n_landmarks = n_landmarks
        self.random_state = random_state

    # -- public API -------------------------------------------------------------------------

    def fit(self, X, sigma=None, init_labels=None, init_rank=None):
        """Learn labels_, n_objects_, rank_, affinity_, V_ and W_ from X (F, N, 2); returns self.

        sigma (N,) pixel noise is accepted for the common interface; the row-normalised V is
        invariant to per-trajectory scaling, so it does not change the result. init_labels (N,)
        (e.g. the previous window's labels, -1 = unknown) is a warm start: it competes with the
        spectral candidates of its number of objects and wins when its silhouette is higher.
        init_rank (with init_labels: the previous window's rank_) narrows the rank scan to the
        three ranks around the same rank per object, init_rank * k / k_init, for each k.
        """
        X = np.asarray(X, dtype=float)
        W = measurement_matrix(X)
        if sigma is not None and np.shape(sigma) != (X.shape[1],):
            raise ValueError(f'sigma must have shape ({X.shape[1]},), got {np.shape(sigma)}')
        N = X.shape[1]
        obs = observed_mask(X)
        usable = obs.sum(axis=0) >= MIN_OBSERVED_FRAMES
        self.usable_ = usable
        self.labels_ = np.full(N, -1, dtype=np.int64)
        self._affinity = None
        self.V_ = np.zeros((N, 0))
        self.rank_ = 0
        self.scores_ = {}
        self.n_objects_ = 0
        self._init = None
        self._init_rank = None if init_rank is None or init_labels is None else int(init_rank)
        # Subspace distances per labelling: most candidate ranks give the same labels; and
        # each group's fitted subspace per member set (labellings permuted or partly equal).
        self._dcache = {}
        self._fits = {}
        try:
            return self._fit(X, W, obs, usable, N, init_labels)
        finally:
            self._dcache, self._fits = {}, {}

    def _fit(self, X, W, obs, usable, N, init_labels):
        """fit() after the shared set-up."""
        if init_labels is not None:
            if np.shape(init_labels) != (N,):
                raise ValueError(f'init_labels must have shape ({N},), got {np.shape(init_labels)}')
            self._init = np.asarray(init_labels, dtype=np.int64)[usable]
        n_usable = int(usable.sum())
        if n_usable == 0:
            return self
        Wu = W[:, usable]
        obs2 = np.vstack([obs, obs])[:, usable]
        self.missing_fraction_ = float(1.0 - obs2.mean())
        n_given = self.n_objects
        if n_given is not None and n_given < 1:
            raise ValueError(f'n_objects must be >= 1, got {n_given}')
        if n_given == 1 or n_usable < 2 * (self.d + 2):
            self._single_object(Wu, obs2, usable)
            return self
        if obs2.all():
            labels, k, r, A, V = self._segment(Wu, n_given, obs2)
            Wf = Wu
        else:
            # Missing data: one run per initial completion rank; the subspace silhouette on
            # the observed entries picks the result, as it picks the rank r.
            runs = [self._fit_missing(Wu, obs2, n_given, f) for f in self.completion_rank_factors]
            labels, k, r, A, V, Wf, _ = max(runs, key=lambda run: run[-1])
        if k == 1:
            self._single_object(Wf, np.ones_like(obs2), usable)
            return self
        if self.outlier_factor is not None:
            labels = subspace.flag_outliers(Wf, labels, k, self._dim(Wf), self.outlier_factor, obs2,
                                            D=self._distances(Wf, labels, k, self._dim(Wf), obs2),
                                            fits=self._fits.setdefault(id(Wf), (Wf, {}))[1])
            if (labels < 0).any():
                # The outliers bent the subspaces the clustering saw; the rest go to the
                # nearest subspace fitted without them.
                for _ in range(3):
                    new = self._reassign(Wf, labels, k, obs2)
                    if np.array_equal(new, labels):
                        break
                    labels = new
        self._store(usable, labels, k, r, A, V, Wf)
        return self

    def fit_predict(self, X, sigma=None, init_labels=None, init_rank=None):
        """labels_ after fit(X, sigma, init_labels, init_rank)."""
        return self.fit(X, sigma, init_labels, init_rank).labels_

    @property
    def affinity_(self):
        """(N, N) powered affinity of V_, computed on first use (the online fits never read it)."""
        if self._affinity is None:
            self._affinity = spectral.powered_affinity(self.V_, self.alpha)
        return self._affinity

    # -- steps --------------------------------------------------------------------------------

    def _distances(self, W, labels, k, dim, observed=None):
        """subspace.affine_subspace_distances, remembered per labelling during one fit."""
        key = (id(W), labels.dtype.str, labels.tobytes(), k, dim, None if observed is None else id(observed))
        hit = self._dcache.get(key)
        if hit is None:
            # W is kept in the entries so that its id stays unique (as observed is).
            fits = self._fits.setdefault(id(W), (W, {}))[1]
            hit = (W, observed, subspace.affine_subspace_distances(W, labels, k, dim, observed, fits=fits))
            self._dcache[key] = hit
        return hit[2]

    def _dim(self, W):
        """Affine subspace dimension usable with 2F rows (d, capped for very short windows)."""
        return max(1, min(self.d, W.shape[0] - 1))

    def _complete(self, W, obs2, n, factor, W0=None):
        """W with holes filled by a rank-4n completion (ms_ros.core.missing); W itself if full."""
        if obs2.all():
            return W
        if n is None:
            rank = self._guess_rank(missing.initial_fill(W, obs2))
        else:
            rank = int(round(factor * n))
        return missing.complete_low_rank(W, obs2, rank, n_iter=self.completion_iter, W0=W0)

    def _fit_missing(self, Wu, obs2, n_given, factor):
        """(labels, k, r, A, V, W completed, silhouette) from a rank-(factor n) first completion."""
        Wf = self._complete(Wu, obs2, n_given, factor)
        labels, k, r, A, V = self._segment(Wf, n_given, obs2)
        if n_given is None and k > 1:
            # The completion rank was a guess; redo it with the rank that k objects allow.
            Wf = self._complete(Wu, obs2, k, factor, W0=Wf)
            labels, k, r, A, V = self._segment(Wf, k, obs2)
        if k > 1:
            for _ in range(self.n_refine):
                # Fill each object's holes from that object's own rank-4 motion (eq. 3), a far
                # better-posed problem than the global fit, then segment again.
                Wf = self._complete_per_object(Wu, obs2, labels, k, Wf)
                labels, k, r, A, V = self._segment(Wf, k, obs2)
                labels = self._reassign(Wf, labels, k, obs2)
        score = -np.inf
        if k > 1:
            D = self._distances(Wf, labels, k, self._dim(Wf), obs2)
            score = subspace.subspace_silhouette(D, labels)
        return labels, k, r, A, V, Wf, score

    def _reassign(self, W, labels, k, obs2):
        """Every trajectory but the outliers (-1, kept) moved to the object subspace nearest on
        its observed entries; labels unchanged if a group would become too small."""
        D = self._distances(W, labels, k, self._dim(W), obs2)
        if not np.isfinite(D).all():
            return labels
        new = np.where(labels >= 0, D.argmin(axis=0), -1)
        return new if np.bincount(new[new >= 0], minlength=k).min() >= self._dim(W) + 2 else labels

    def _complete_per_object(self, W, obs2, labels, k, Wf):
        """W completed column block by block: each group with its own rank-(d+1) model."""
        out = Wf.copy()
        for j in range(k):
            cols = labels == j
            if cols.sum() > self.d + 1:
                out[:, cols] = missing.complete_low_rank(
                    W[:, cols], obs2[:, cols], self.d + 1, n_iter=self.completion_iter, W0=Wf[:, cols])
        return out

    def _guess_rank(self, W):
        """Rank for completing W before n is known: singular values above 1e-3 s_1, in [4, 4 n_max]."""
        s = np.linalg.svd(W - W.mean(axis=1, keepdims=True), compute_uv=False)
        r = int((s > 1e-3 * s[0]).sum())
        return int(np.clip(r, 4, 4 * self.n_max))

    def _candidate_ks(self, n_given, N):
        """Numbers of objects to try: the given one, or 2..n_max limited by N."""
        if n_given is not None:
            return [n_given]
        k_max = max(2, min(self.n_max, N // (self.d + 2)))
        return list(range(2, k_max + 1))

    def _candidate_ranks(self, k):
        """Ranks to scan for k objects: rank_factors[0] k .. rank_factors[1] k, or near a warm start."""
        lo, hi = max(1, self.rank_factors[0] * k), self.rank_factors[1] * k
        k_init = 0 if self._init is None else np.unique(self._init[self._init >= 0]).size
        if self._init_rank is None or k_init < 1 or self._init_rank < 1:
            return range(lo, hi + 1)
        # The previous window's rank per object (degenerate motions have fewer than 4).
        centre = int(np.clip(round(self._init_rank * k / k_init), lo, hi))
        return range(max(lo, centre - 1), min(hi, centre + 1) + 1)

    def _segment(self, W, n_given, observed=None):
        """(labels, k, r, affinity, V_r): best candidate over k and r by subspace silhouette."""
        rng = np.random.default_rng(self.random_state)
        self._observed = observed
        N = W.shape[1]
        Wc = W - W.mean(axis=1, keepdims=True) if self.centre else W
        # One SVD; every candidate rank is a slice of its right singular vectors.
        s, Vt = spectral.right_singular_vectors(Wc)
        r_cap = max(1, int((s > s[0] * 1e-6).sum())) if s.size and s[0] > 0 else 1
        ks = self._candidate_ks(n_given, N)
        ranks = {}
        for k in ks:
            for r in self._candidate_ranks(k):
                ranks.setdefault(min(r, r_cap), []).append(k)
        dim = self._dim(W)
        best = {}
        self._scan(W, Vt, ranks, dim, rng, best, repair=False)
        self._warm_start_candidate(W, dim, best)
        failed = {r: [k for k in ks if k in best and not np.isfinite(best[k][0])] for r, ks in ranks.items()}
        failed = {r: ks for r, ks in failed.items() if ks}
        if failed:
            # Every labelling of some k had a group too small to be an object: scan that k
            # again, setting the isolated trajectories aside during k-means.
            for ks in failed.values():
                for k in ks:
                    best.pop(k, None)
            self._scan(W, Vt, failed, dim, rng, best, repair=True)
        self.candidates_ = {kk: (v[0], v[1], v[2]) for kk, v in best.items()}
        if n_given is not None:
            k = n_given
        else:
            k = self._select_k(W, best, dim)
        if k == 1:
            return np.zeros(N, dtype=np.int64), 1, 0, None, Vt[:min(4, Vt.shape[0])].T
        score, labels, r, A = best[k]
        self.silhouette_ = score
        return labels, k, r, A, Vt[:r].T

    def _warm_start_candidate(self, W, dim, best):
        """Let init_labels compete for its number of objects (unknown members join the nearest group)."""
        init = self._init
        if init is None or init.shape != (W.shape[1],) or (init >= 0).sum() == 0:
            return
        ids = np.unique(init[init >= 0])
        k = ids.size
        if k not in best:
            return
        labels = np.where(init >= 0, np.searchsorted(ids, init), -1)
        D = self._distances(W, labels, k, dim)
        if not np.isfinite(D).all():
            return
        labels = np.where(labels >= 0, labels, D.argmin(axis=0))
        D = self._distances(W, labels, k, dim, self._observed)
        score = subspace.subspace_silhouette(D, labels)
        if score <= best[k][0]:
            return
        # The silhouette alone favours the old labelling when a group has shrunk to a compact
        # patch (after an occlusion): its poor subspace pushes newly seen members of that object
        # to another one. The old labelling must also fit about as well (K-subspaces
        # objective, within WARM_DISTANCE_SLACK: over 8 frames of slow motions a cut 43 % wrong
        # fitted 2 % better than the old labelling at silhouette 0.52 against 0.98, occlusion
        # seed 18).
        D_best = self._distances(W, best[k][1], k, dim, self._observed)
        if subspace.total_distance(D, labels) <= WARM_DISTANCE_SLACK * subspace.total_distance(D_best, best[k][1]):
            best[k] = (score, labels, best[k][2], best[k][3])

    def _scan(self, W, Vt, ranks, dim, rng, best, repair):
        """Cluster at every candidate rank r for the object counts ranks[r]; keep the best per k."""
        observed = self._observed
        N = W.shape[1]
        landmarks = None
        if self.max_dense is not None and N > self.max_dense:
            # Many trajectories: the spectral embedding from a fixed random subset (Nystrom),
            # O(N m) per rank instead of the N x N affinity.
            m = max(self.n_landmarks, 2 * (self.d + 2) * max(max(ks) for ks in ranks.values()))
            landmarks = np.sort(np.random.default_rng(self.random_state).choice(N, min(m, N), replace=False))
        embeddings = self._embeddings(Vt, ranks, landmarks)
        runs = [(r, k) for r in sorted(ranks) for k in sorted(set(ranks[r]))]
        Ys = [spectral.normalize_rows(embeddings[r][:, :k]) for r, k in runs]
        if repair or any(Y.shape[1] != k for Y, (_, k) in zip(Ys, runs)):
            found = [self._cluster(Y, k, rng, W, dim, repair) for Y, (_, k) in zip(Ys, runs)]
        else:
            # Plain k-means at every (r, k): one batched call, the same draws and labels.
            found = spectral.kmeans_many(Ys, rng, n_init=self.n_init)
        for (r, k), labels in zip(runs, found):
            D = self._distances(W, labels, k, dim, observed)
            score = subspace.subspace_silhouette(D, labels)
            self.scores_[(k, r)] = score
            if k not in best or score > best[k][0]:
                best[k] = (score, labels, r, None)

    def _embeddings(self, Vt, ranks, landmarks=None):
        """{r: (N, k_top) spectral embedding of rank r}: top eigenvectors of the normalised affinity.

        Ranks that need the same number of eigenvectors are solved together, one stack of
        float32 affinities (half the memory traffic) and one batched block Lanczos
        (spectral.batched_normalized_top_eigenvectors), in stacks that stay in the cache. With
        landmarks, the stack holds the landmarks' affinities and each rank's eigenvectors are
        extended to every trajectory (Nystrom). The affinity of the winner is recomputed on demand.
        """
        N = Vt.shape[1]
        n = N if landmarks is None else landmarks.size
        # A stack larger than the cache would be streamed from memory at every Lanczos step.
        per_stack = max(1, STACK_BYTES // (4 * n * n))
        groups = {}
        for r in sorted(ranks):
            groups.setdefault(max(ranks[r]), []).append(r)
        chunks = [(k_top, rs[i:i + per_stack]) for k_top, rs in groups.items()
                  for i in range(0, len(rs), per_stack)]
        out = {}
        extension = None if landmarks is None else np.empty((N, n), np.float32)
        for k_top, rs in chunks:
            A = np.empty((len(rs), n, n), dtype=np.float32)
            for i, r in enumerate(rs):
                V = Vt[:r].T if landmarks is None else Vt[:r, landmarks].T
                spectral.powered_affinity(V, self.alpha, out=A[i])
            w, U = spectral.batched_normalized_top_eigenvectors(A, k_top)
            for i, r in enumerate(rs):
                out[r] = U[i] if landmarks is None else spectral.nystrom_extension(
                    Vt[:r].T, landmarks, A[i], w[i], U[i], self.alpha, out=extension)
        return out

    def _cluster(self, Y, k, rng, W, dim, repair):
        """k-means labels of the embedding Y, without groups too small to be an object.

        An isolated trajectory (a tracking failure, a badly filled hole) can take a k-means
        group of its own; such members are set aside, the rest clustered again, and they join
        the nearest of the resulting object subspaces.
        """
        labels = spectral.kmeans(Y, k, rng, n_init=self.n_init)
        if not repair:
            return labels
        counts = np.bincount(labels, minlength=k)
        small = counts[labels] < dim + 2
        if not small.any() or (~small).sum() < k * (dim + 2):
            return labels
        keep = ~small
        labels = np.empty_like(labels)
        labels[keep] = spectral.kmeans(Y[keep], k, rng, n_init=self.n_init)
        labels[small] = 0
        D = self._distances(W[:, keep], labels[keep], k, dim)
        if np.isfinite(D).all(axis=0).any():
            Dall = self._distances(W, np.where(keep, labels, -1), k, dim)
            labels[small] = Dall[:, small].argmin(axis=0)
        return labels

    def _select_k(self, W, best, dim):
        """Fewest objects whose fit residual is within tau of the best one (1..n_max)."""
        rss = {}
        for k, (score, labels, _, _) in best.items():
            if np.isfinite(score):
                D = self._distances(W, labels, k, dim)
                rss[k] = float(D[labels, np.arange(labels.size)].mean())
        if not rss:
            return 1
        self.residuals_ = rss
        # One object when no split separates well; the residual cannot say this on its own,
        # because splitting one body under perspective still lowers the fit residual.
        if max(best[k][0] for k in best) < self.min_silhouette:
            return 1
        floor = min(rss.values())
        return min(kk for kk, v in rss.items() if v <= self.tau * floor)

    def _single_object(self, W, obs2, usable):
        """Everything usable is one object (n = 1 given or estimated, or too few points)."""
        labels = np.zeros(W.shape[1], dtype=np.int64)
        Wf = self._complete(W, obs2, 1, 4)
        r = min(4, *Wf.shape)
        Wc = Wf - Wf.mean(axis=1, keepdims=True) if self.centre else Wf
        V = np.linalg.svd(Wc, full_matrices=False)[2][:r].T
        if self.outlier_factor is not None and W.shape[1] >= self._dim(Wf) + 2:
            labels = subspace.flag_outliers(Wf, labels, 1, self._dim(Wf), self.outlier_factor, obs2)
        self._store(usable, labels, 1, r, None, V, Wf)

    def _store(self, usable, labels, k, r, A, V, W):
        """Learned attributes over all N trajectories (unusable ones: label -1, zero rows)."""
        N = usable.size
        # Objects numbered by decreasing size, so ids do not depend on k-means' order.
        ids, counts = np.unique(labels[labels >= 0], return_counts=True)
        order = ids[np.argsort(-counts, kind='stable')]
        remap = np.full(max(k, labels.max() + 1, 1), -1, dtype=np.int64)
        remap[order] = np.arange(order.size)
        full = np.full(N, -1, dtype=np.int64)
        full[usable] = np.where(labels >= 0, remap[np.maximum(labels, 0)], -1)
        self.labels_ = full
        self.n_objects_ = int(order.size) if k > 1 else 1
        self.rank_ = int(r)
        self._affinity = None
        self.V_ = np.zeros((N, V.shape[1]))
        self.V_[usable] = spectral.normalize_rows(V)
        self.W_ = W
