"""Greedy (hill-climbing) sorting of the shape interaction matrix (Costeira & Kanade 1998, 4.1)."""
import numpy as np


def greedy_sort(Q2, start=None):
    """Permutation that grows the sorted set by the candidate of largest C_j^k (eq. 44).

    Q2 is the N x N matrix of squared entries Q_ij^2. The cost of every candidate is kept
    and updated by one row per step, so the whole sort is O(N^2). The paper does not say
    which feature starts; by default it is the one with the largest off-diagonal
    interaction energy (diagonal entries measure no interaction, note 3).
    """
    Q2 = np.asarray(Q2, dtype=float)
    N = Q2.shape[0]
    if N == 0:
        return np.zeros(0, dtype=int)
    if start is None:
        start = int(np.argmax(Q2.sum(axis=1) - np.diag(Q2)))
    order = np.empty(N, dtype=int)
    taken = np.zeros(N, dtype=bool)
    cost = np.zeros(N)
    current = start
    for k in range(N):
        order[k] = current
        taken[current] = True
        if k == N - 1:
            break
        cost += Q2[current]
        # Already sorted features are never candidates again.
        current = int(np.argmax(np.where(taken, -np.inf, cost)))
    return order


def energy_profile(Q2_sorted):
    """eps(m) = sum_{i,j<=m} Q*_ij^2 for m = 1..N (eq. 50), as an (N,) array."""
    Q2_sorted = np.asarray(Q2_sorted, dtype=float)
    # The m-th column adds its interaction with the first m-1 (twice, by symmetry) and its diagonal.
    lower = np.tril(Q2_sorted, k=-1).sum(axis=1)
    return np.cumsum(2.0 * lower + np.diag(Q2_sorted))
