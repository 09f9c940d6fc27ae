"""Combining pairwise segmentations over many frames (Vidal & Ma 2006, note 9).

Each consecutive pair of frames gives memberships P(j, k) for the features it
observes. Labels of different pairs are arbitrary, so each pair is first aligned
to the running combination (Hungarian method on the membership overlap), then the
memberships are merged with Bayes' rule (independent pairs, uniform prior:
log-posteriors add) and every feature goes to its most probable group.
"""
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import logsumexp

# Memberships are mixed with a uniform floor so that one confident but wrong pair
# cannot veto a group forever (log 0).
MEMBERSHIP_FLOOR = 1e-3


def align_labels(reference, P):
    """Column permutation perm with P[:, perm] best matching reference (both (m, n)), Hungarian."""
    overlap = reference.T @ P
    rows, cols = linear_sum_assignment(-overlap)
    perm = np.empty(P.shape[1], dtype=int)
    perm[rows] = cols
    return perm


def _log_membership(P, floor):
    n = P.shape[1]
    return np.log((1 - floor) * P + floor / n)


def combine_pairwise(pairs, n_points, n, floor=MEMBERSHIP_FLOOR, passes=2):
    """Merge pairwise memberships into one segmentation with consistent labels (note 9).

    pairs: list of (index (m,) into the N features, memberships (m, n)).
    Returns (labels (N,) with -1 for features no pair observed, posterior (N, n),
    permutations applied to each pair).
    """
    logpost = np.zeros((n_points, n))
    seen = np.zeros(n_points, bool)
    perms = [np.arange(n) for _ in pairs]
    # Process the largest pairs first: they anchor the labels most reliably.
    order = sorted(range(len(pairs)), key=lambda i: -len(pairs[i][0]))
    for i in order:
        idx, P = pairs[i]
        common = seen[idx]
        if np.any(common):
            ref = np.exp(logpost[idx[common]] - logsumexp(logpost[idx[common]], axis=1, keepdims=True))
            perms[i] = align_labels(ref, P[common])
        logpost[idx] += _log_membership(P[:, perms[i]], floor)
        seen[idx] = True
    for _ in range(passes - 1):
        # Re-align every pair against the combination of all the others.
        for i, (idx, P) in enumerate(pairs):
            own = _log_membership(P[:, perms[i]], floor)
            rest = logpost[idx] - own
            ref = np.exp(rest - logsumexp(rest, axis=1, keepdims=True))
            perm = align_labels(ref, P)
            logpost[idx] += _log_membership(P[:, perm], floor) - own
            perms[i] = perm
    post = np.exp(logpost - logsumexp(logpost, axis=1, keepdims=True))
    labels = np.where(seen, np.argmax(logpost, axis=1), -1)
    post[~seen] = np.nan
    return labels, post, perms
