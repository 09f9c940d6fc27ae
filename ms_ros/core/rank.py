"""Rank of the measurement matrix from the noise model (Costeira & Kanade 1998, section 9)."""
import numpy as np


def noise_energy(sigma, n_frames, n_features=None, observed=None):
    """Expected noise energy E||E||_F^2 = sum_p sum_f (pi_u^2 + pi_v^2) (eqs. 82-86).

    sigma is a scalar pixel std (isotropic, uncorrelated u and v) or an (N,) per-feature std
    from a tracker; observed, when given, is the (F, N) mask of the entries that enter W.
    A scalar sigma needs n_features (or observed).
    """
    sigma = np.asarray(sigma, dtype=float)
    if observed is not None:
        counts = np.asarray(observed, dtype=bool).sum(axis=0)
    else:
        size = sigma.size if sigma.ndim else n_features
        if size is None:
            raise ValueError('a scalar sigma needs n_features or an observed mask')
        counts = np.full(size, n_frames)
    var = np.broadcast_to(sigma ** 2, counts.shape)
    # pi_u^2 + pi_v^2 = 2 sigma^2 for an isotropic tracker covariance (eq. 85).
    return float(np.sum(2.0 * var * counts))


def rank_from_singular_values(singular_values, noise, T=1.0, min_rank=0, max_rank=None):
    """Smallest r with sigma_{r+1}^2 + ... + sigma_N^2 <= T * noise (eqs. 79, 86).

    The paper's procedure (end of section 9) states the tail sum without squares and from
    sigma_r; we use the squared tail of eqs. 73-79, which is what its derivation bounds.
    The result is clipped to [min_rank, max_rank].
    """
    s2 = np.asarray(singular_values, dtype=float) ** 2
    # tail[r] = sum_{i >= r} s2[i] (0-based), the residual of the best rank-r approximation.
    tail = np.concatenate([np.cumsum(s2[::-1])[::-1], [0.0]])
    r = int(np.flatnonzero(tail <= T * noise)[0])
    hi = s2.size if max_rank is None else min(max_rank, s2.size)
    return int(np.clip(r, min(min_rank, hi), hi))


def estimate_rank(W, sigma=1.0, T=1.0, min_rank=0, max_rank=None):
    """Rank of a complete 2F x N matrix W under pixel noise sigma (scalar or (N,)), section 9."""
    W = np.asarray(W, dtype=float)
    s = np.linalg.svd(W, compute_uv=False)
    noise = noise_energy(sigma, W.shape[0] // 2, W.shape[1])
    return rank_from_singular_values(s, noise, T, min_rank, max_rank)
