"""scikit-learn style estimators for every model of Vidal & Ma 2006 (Table 1), PDA + EM.

fit(X) with X (F, N, 2) pixels (NaN = unobserved): on two frames, pure two-view
segmentation (PDA, Algorithm 1 and its section-4 extensions, then EM, section 5.2);
on more frames, every consecutive pair is segmented on the features it observes
and the pairwise memberships are merged with Bayes' rule (note 9).
"""
import numpy as np

from ms_ros.core import pda_2d, pda_3d
from ms_ros.core.pda_em import em_refine
from ms_ros.core.pda_multiframe import combine_pairwise
from ms_ros.core.trajectories import observed_mask


def segment_pair(model, n, delta=0.02, em_iterations=50, em_tol=1e-5, sigma=None):
    """PDA initialisation then EM (section 5.2) on one pair: (params, labels, memberships, EMResult)."""
    params = model.initialise(n, delta)
    em = em_refine(model, params, max_iter=em_iterations, tol=em_tol, sigma=sigma)
    return em.params, em.labels, em.responsibilities, em


class _PDASegmenter:
    """Common estimator: n_objects (None = eq. 8/32/39), kappa, delta (eq. 13), EM cap and tolerance.

    flow=True reads x2 - x1 of consecutive frames as optical flow at x1 (sections 3.x.2, 4.1.2).
    n_max bounds the number of motions tried by model selection.
    """
    model_class = None
    # Defaults of kappa (eqs. 8, 32, 39) for Hartley-normalised data, tuned on 500 px
    # synthetic two-view scenes with 0.5 px noise (bench/bench_pda.py); they separate
    # 2 from 3 motions but may report 2 for a single motion.
    default_kappa = 1e-6

    def __init__(self, n_objects=None, kappa=None, delta=0.02, em_iterations=50, em_tol=1e-5,
                 flow=False, n_max=4):
        self.n_objects = n_objects
        self.kappa = kappa
        self.delta = delta
        self.em_iterations = em_iterations
        self.em_tol = em_tol
        self.flow = flow
        self.n_max = n_max

    def _model(self, x1, x2):
        return self.model_class(x1, x2, flow=self.flow)

    def _min_points(self, n):
        return max(self.model_class.min_correspondences(max(n, 1)), self.model_class.min_points * max(n, 1))

    def fit(self, X, sigma=None):
        """Segment trajectories X (F, N, 2); sigma an optional (N,) pixel noise std per feature."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 3 or X.shape[2] != 2:
            raise ValueError(f'trajectories must have shape (F, N, 2), got {X.shape}')
        if X.shape[0] < 2:
            raise ValueError(f'two-view segmentation needs at least 2 frames, got {X.shape[0]}')
        if np.any(np.isinf(X)):
            raise ValueError('trajectories contain infinite values')
        if self.n_objects is not None and self.n_objects < 1:
            raise ValueError(f'n_objects must be >= 1, got {self.n_objects}')
        F, N, _ = X.shape
        sig = None if sigma is None else np.broadcast_to(np.asarray(sigma, float), (N,))
        kappa = self.default_kappa if self.kappa is None else self.kappa
        obs = observed_mask(X)
        pairs = []
        for f in range(F - 1):
            idx = np.flatnonzero(obs[f] & obs[f + 1])
            if idx.size >= self._min_points(self.n_objects or 1):
                pairs.append((f, idx, self._model(X[f, idx], X[f + 1, idx])))
        if not pairs:
            raise ValueError(f'no pair of consecutive frames observes the {self._min_points(self.n_objects or 1)} '
                             'features this model needs')
        if self.n_objects is None:
            votes = [m.select_n(kappa, self.n_max) for _, _, m in pairs]
            n = int(np.bincount(votes).argmax())
        else:
            n = int(self.n_objects)
        results = []
        for f, idx, model in pairs:
            if idx.size < self._min_points(n):
                continue
            s = None if sig is None else sig[idx]
            params, _, P, em = segment_pair(model, n, self.delta, self.em_iterations, self.em_tol, s)
            results.append((f, idx, model, params, P, em))
        if not results:
            raise ValueError(f'no pair of consecutive frames observes the {self._min_points(n)} features '
                             f'needed for {n} motions')
        labels, post, perms = combine_pairwise([(r[1], r[4]) for r in results], N, n)
        self.labels_ = labels
        self.n_objects_ = n
        self.responsibilities_ = post
        self.pair_labels_ = []
        self.pair_models_ = []
        for (f, idx, model, params, P, em), perm in zip(results, perms):
            pl = np.full(N, -1)
            inv = np.argsort(perm)
            pl[idx] = inv[np.argmax(P, axis=1)]
            self.pair_labels_.append(pl)
            self.pair_models_.append((f, self._final_models(model, labels[idx], n)))
        self.frame_pairs_ = [(r[0], r[0] + 1) for r in results]
        self.em_iterations_ = [r[5].n_iter for r in results]
        # The newest pair describes the current motion (the outputs carry the newest stamp).
        self.models_ = self.pair_models_[-1][1]
        return self

    def _final_models(self, model, labels, n):
        """Per-group parameters in pixels fitted to the final labels (None where a group is too small)."""
        out = []
        for k in range(n):
            w = (labels == k).astype(float)
            out.append(model.to_pixels(model.fit(w)) if w.sum() >= model.min_points else None)
        return out

    def fit_predict(self, X, sigma=None):
        """fit(X, sigma).labels_."""
        return self.fit(X, sigma).labels_


class PDATranslational2D(_PDASegmenter):
    """2-D translations, hyperplanes in C^2 (section 3.1, eqs. 14-17); models_ [{'T'}]."""
    model_class = pda_2d.Translational2D
    default_kappa = 2e-5


class PDASimilarity2D(_PDASegmenter):
    """2-D similarities, hyperplanes in C^3 (section 3.2, eqs. 18-20); models_ [{'lambda','theta','R','T'}]."""
    model_class = pda_2d.Similarity2D
    default_kappa = 1e-7


class PDAAffine2D(_PDASegmenter):
    """2-D affine motions, hyperplanes in C^4 (section 3.3, eqs. 21-25); models_ [{'A'}]."""
    model_class = pda_2d.Affine2D
    default_kappa = 1e-8


class PDATranslational3D(_PDASegmenter):
    """3-D translations, epipolar lines on planes of R^3 (section 4.1, eqs. 26-27); models_ [{'epipole'}]."""
    model_class = pda_3d.Translational3D
    default_kappa = 1e-4


class PDAFundamental(_PDASegmenter):
    """3-D rigid motions, multibody fundamental matrix (section 4.2, eqs. 29-33); models_ [{'F','epipole'}]."""
    model_class = pda_3d.Fundamental
    default_kappa = 1e-9


class PDAHomography(_PDASegmenter):
    """3-D homographies via complex homographies (section 4.3, eqs. 35-41, Theorem 1); models_ [{'H'}].

    complexification: 'all' (the three of Theorem 1, alone and combined) or one row pair such as (0, 1).
    """
    model_class = pda_3d.Homography
    default_kappa = 3e-8

    def __init__(self, n_objects=None, kappa=None, delta=0.02, em_iterations=50, em_tol=1e-5,
                 flow=False, n_max=4, complexification='all'):
        super().__init__(n_objects, kappa, delta, em_iterations, em_tol, flow, n_max)
        self.complexification = complexification

    def _model(self, x1, x2):
        return pda_3d.Homography(x1, x2, flow=self.flow, complexification=self.complexification)
