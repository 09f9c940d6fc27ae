"""Block detection on the sorted shape interaction matrix (Costeira & Kanade 1998, 4.2-4.3)."""
import numpy as np

BLOCK_RANKS = (2, 3, 4)  # a line, a plane, a full 3-D object (section 4.2, section 8)


def rank_jump_columns(eps, rank):
    """c(k), k = 0..rank: number of sorted columns after which floor(eps) first reaches k (eq. 50).

    c(0) = 0 and c(rank) = N (eps(N) = rank(Q), eq. 51). One column adds at most
    2 Q_mm - Q_mm^2 <= 1 to eps, so the c(k) strictly increase.
    """
    eps = np.asarray(eps, dtype=float)
    N = eps.size
    levels = np.arange(1, rank, dtype=float)
    # Round-off keeps eps a hair below a whole number at exact block ends.
    inner = np.searchsorted(eps, levels - 1e-9, side='left') + 1
    cols = np.concatenate([[0], np.minimum(inner, N), [N]]).astype(int)
    return np.maximum.accumulate(cols)


def block_energy_table(Q2_sorted):
    """2-D prefix sums P with P[a, b] = sum of Q*^2 over the leading a x b corner."""
    P = np.zeros((Q2_sorted.shape[0] + 1,) * 2)
    P[1:, 1:] = np.cumsum(np.cumsum(Q2_sorted, axis=0), axis=1)
    return P


def detect_blocks(Q2_sorted, eps, rank, n_blocks=None, block_ranks=BLOCK_RANKS):
    """Blocks of rank 2, 3 or 4 summing to rank that keep most energy in the blocks (4.2).

    Block K ends at the rank-jump column of the cumulative rank r_1 + ... + r_K (fig. 5);
    among all such rank sequences (exactly n_blocks of them when given) the one whose
    diagonal blocks hold the largest part of ||Q*||_F^2 wins (eq. 51). Solved by dynamic
    programming over the cumulative rank instead of listing the sequences.
    Returns (bounds, ranks): bounds (K+1,) sorted positions 0 = b_0 < ... < b_K = N.
    """
    cols = rank_jump_columns(eps, rank)
    P = block_energy_table(Q2_sorted)

    def energy(a, b):
        return P[b, b] - P[a, b] - P[b, a] + P[a, a]

    max_blocks = rank // min(block_ranks)
    best = np.full((max_blocks + 1, rank + 1), -np.inf)
    back = np.zeros((max_blocks + 1, rank + 1), dtype=int)
    best[0, 0] = 0.0
    for j in range(1, max_blocks + 1):
        for k in range(rank + 1):
            for p in block_ranks:
                if k - p < 0 or not np.isfinite(best[j - 1, k - p]):
                    continue
                value = best[j - 1, k - p] + energy(cols[k - p], cols[k])
                if value > best[j, k]:
                    best[j, k], back[j, k] = value, p
    if n_blocks is not None:
        if not 0 < n_blocks <= max_blocks or not np.isfinite(best[n_blocks, rank]):
            raise ValueError(f'rank {rank} cannot be split into {n_blocks} blocks of rank '
                             f'{"/".join(map(str, block_ranks))}')
        j = n_blocks
    else:
        # Ties (equal energy) go to fewer blocks: the coarser reading of the same matrix.
        j = int(np.argmax(best[:, rank]))
    ranks, k = [], rank
    while j > 0:
        p = back[j, k]
        ranks.append(int(p))
        k -= p
        j -= 1
    ranks = ranks[::-1]
    bounds = cols[np.concatenate([[0], np.cumsum(ranks)])]
    return bounds.astype(int), ranks


def block_subspaces(V_sorted, bounds, ranks, exclude=None):
    """Orthonormal (r, r_K) basis of each block's rows of V: the subspace block K spans."""
    bases = []
    for K, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        rows = np.arange(a, b)
        if exclude is not None and np.count_nonzero(~exclude[a:b]) >= ranks[K]:
            rows = rows[~exclude[a:b]]
        _, _, Vt = np.linalg.svd(V_sorted[rows], full_matrices=False)
        bases.append(Vt[:ranks[K]].T)
    return bases


def boundary_check(V_sorted, bounds, ranks, alpha):
    """Block index of every sorted feature after re-assigning those within alpha of a limit (4.3).

    The noise in eps makes the limiting column uncertain by alpha columns (fig. 7). Each
    feature in that band goes to the block onto whose subspace (spanned by the block's
    rows of V, band excluded) its row of V projects with most energy: the test of linear
    dependence on the neighbouring features the paper prescribes.
    """
    N = V_sorted.shape[0]
    labels = np.repeat(np.arange(len(ranks)), np.diff(bounds))
    if len(ranks) < 2 or alpha <= 0:
        return labels
    band = np.zeros(N, dtype=bool)
    for b in bounds[1:-1]:
        band[max(0, b - alpha):min(N, b + alpha)] = True
    bases = block_subspaces(V_sorted, bounds, ranks, exclude=band)
    energies = np.stack([np.sum((V_sorted[band] @ B) ** 2, axis=1) for B in bases], axis=1)
    labels[band] = np.argmax(energies, axis=1)
    return labels
