"""EM refinement of a mixture of motion models initialised by PDA ("PDA + EM", section 5.2).

A model object (see pda_2d / pda_3d) supplies `fit(weights, prev=None) -> params`
(weighted least squares of one motion) and `residuals(params) -> (N,)` geometric
residuals in its normalised coordinates, `dof` (dimension of a residual) and
`pixel_scale` (normalised units per pixel). Residuals are modelled as isotropic
Gaussians with one shared variance, the usual mixture of motion models.
"""
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

# Lower bound on the noise std in pixels: exact synthetic data would otherwise
# give sigma -> 0 and infinitely sharp (numerically useless) memberships.
MIN_SIGMA_PX = 0.05


@dataclass
class EMResult:
    """Refined parameters, hard labels, memberships (N, n), iterations used and convergence flag."""
    params: list
    labels: np.ndarray
    responsibilities: np.ndarray
    residuals: np.ndarray
    sigma: float
    n_iter: int
    converged: bool


def residual_matrix(model, params):
    """(N, n) residual of every point under every motion."""
    return np.stack([model.residuals(p) for p in params], axis=1)


def _e_step(R, log_pi, var, dof):
    """Memberships and log-likelihood of isotropic Gaussian residuals (E-step)."""
    logp = log_pi[None, :] - 0.5 * R ** 2 / var - 0.5 * dof * np.log(2 * np.pi * var)
    norm = logsumexp(logp, axis=1, keepdims=True)
    return np.exp(logp - norm), float(np.sum(norm))


def _variance(R, W, dof, sigma, floor):
    if sigma is not None:
        return np.maximum(sigma, floor) ** 2
    var = np.sum(W * R ** 2) / max(dof * np.sum(W), 1e-300)
    return np.full(R.shape[0], max(var, floor ** 2))


def em_refine(model, params, max_iter=50, tol=1e-5, sigma=None):
    """EM for the mixture of motions starting from params (section 5.2, "PDA + EM").

    sigma: optional (N,) per-point noise std in pixels (then held fixed, not estimated).
    Stops after max_iter iterations or when memberships change by less than tol.
    max_iter=0 only computes memberships of the initial parameters.
    """
    n = len(params)
    floor = MIN_SIGMA_PX * model.pixel_scale
    sig = None if sigma is None else np.asarray(sigma, float) * model.pixel_scale
    R = residual_matrix(model, params)
    W = np.eye(n)[np.argmin(R, axis=1)]
    var = _variance(R, W, model.dof, sig, floor)[:, None]
    log_pi = np.log(np.maximum(W.mean(axis=0), 1e-6))
    W, ll = _e_step(R, log_pi, var, model.dof)
    converged, it = max_iter == 0, 0
    for it in range(1, max_iter + 1):
        # M-step: weighted fit of each motion, mixing proportions and shared variance.
        new_params = []
        for k in range(n):
            if W[:, k].sum() < model.min_points * 0.5:
                new_params.append(params[k])
            else:
                new_params.append(model.fit(W[:, k], prev=params[k]))
        params = new_params
        R = residual_matrix(model, params)
        log_pi = np.log(np.maximum(W.mean(axis=0), 1e-6))
        var = _variance(R, W, model.dof, sig, floor)[:, None]
        W_new, ll_new = _e_step(R, log_pi, var, model.dof)
        change = float(np.max(np.abs(W_new - W))) if W.size else 0.0
        W, ll_old, ll = W_new, ll, ll_new
        if change < tol or abs(ll - ll_old) <= tol * max(abs(ll), 1.0) * 1e-3:
            converged = True
            break
    labels = np.argmax(W, axis=1)
    return EMResult(params=list(params), labels=labels, responsibilities=W, residuals=R,
                    sigma=float(np.sqrt(np.median(var)) / model.pixel_scale), n_iter=it,
                    converged=converged)


def refit_hard(model, labels, n, params=None, rounds=2):
    """Fit each motion to its hard group, then reassign by residual; a few rounds (k-means style).

    Used after PDA has grouped the data when a model's parameters come from a
    per-group fit (eight-point, DLT) rather than directly from the normals.
    """
    labels = np.asarray(labels)
    if params is not None:
        # Start from the given motions: the labels they induce, not the ones passed in.
        labels = np.argmin(residual_matrix(model, params), axis=1)
    for _ in range(max(rounds, 1)):
        new = []
        for k in range(n):
            w = (labels == k).astype(float)
            prev = None if params is None else params[k]
            if w.sum() < model.min_points:
                # Too few points for a determined fit: keep what PDA gave, else fit on all.
                new.append(prev if prev is not None else model.fit(np.ones_like(w)))
            else:
                new.append(model.fit(w, prev=prev))
        params = new
        labels = np.argmin(residual_matrix(model, params), axis=1)
    return params, labels
