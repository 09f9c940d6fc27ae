"""Trajectory arrays and the measurement matrix W (Costeira & Kanade 1998, eq. 1).

Convention used everywhere in core/: trajectories are an array X of shape
(F, N, 2), frame f, feature p, pixel coordinates (u, v); NaN marks a feature not
observed in that frame.
"""
import numpy as np


def measurement_matrix(X):
    """W = [U; V], 2F x N: row f holds u of frame f, row F+f its v (eq. 1)."""
    X = np.asarray(X, dtype=float)
    if X.ndim != 3 or X.shape[2] != 2:
        raise ValueError(f'trajectories must have shape (F, N, 2), got {X.shape}')
    return np.concatenate([X[:, :, 0], X[:, :, 1]], axis=0)


def trajectories_from_W(W):
    """Inverse of measurement_matrix: (2F, N) -> (F, N, 2)."""
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] % 2:
        raise ValueError(f'W must be 2F x N, got {W.shape}')
    F = W.shape[0] // 2
    return np.stack([W[:F], W[F:]], axis=2)


def observed_mask(X):
    """(F, N) bool: True where both coordinates are finite."""
    X = np.asarray(X, dtype=float)
    return np.isfinite(X).all(axis=2)
