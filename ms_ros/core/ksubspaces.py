"""K-subspaces refinement of a labelling (Bradley & Mangasarian 2000; Tseng 2000).

Spectral clustering of the shape interaction matrix finds the right neighbourhood but, with
dependent motions (a moving camera: every object's motion shares the camera's), short windows
leave a share of one object in another's group. Alternating "fit each group's affine subspace
of dimension d" and "move every trajectory to its nearest subspace" lowers the total distance
to the subspaces at each step and puts those trajectories back. Hand-written: no library
offers subspace clustering's K-subspaces step.
"""
import numpy as np

from ms_ros.core import subspace
from ms_ros.core.subspace import total_distance


def refine_labels(W, labels, k, d=3, max_iter=5, min_members=None):
    """(labels, total distance) after at most max_iter K-subspaces steps from `labels`.

    W: 2F x N complete measurement matrix (eq. 1). Trajectories labelled -1 (outliers) stay -1.
    A step is kept only while the total distance falls and every group keeps min_members
    (default d + 2, the fewest that fit and check a subspace), so the result is never worse
    than the input by that objective, nor has an object disappeared.
    """
    labels = np.asarray(labels, np.int64).copy()
    min_members = d + 2 if min_members is None else int(min_members)
    keep = labels >= 0
    D = subspace.affine_subspace_distances(W, labels, k, d)
    if not np.isfinite(D[:, keep]).all():
        return labels, np.inf
    cost = total_distance(D, labels)
    for _ in range(max_iter):
        new = np.where(keep, D.argmin(axis=0), -1)
        if np.array_equal(new, labels):
            break
        if np.bincount(new[keep], minlength=k).min() < min_members:
            break
        D_new = subspace.affine_subspace_distances(W, new, k, d)
        cost_new = total_distance(D_new, new)
        if not cost_new < cost:
            break
        labels, D, cost = new, D_new, cost_new
    return labels, cost


def refine_if_better(W, labels, k, d=3, max_iter=5):
    """refine_labels, kept only if the subspace silhouette does not fall (else the input labels).

    The total distance alone lets a degenerate (planar, linear) object's over-sized subspace
    take another's trajectories; the silhouette does not reward that.
    """
    labels = np.asarray(labels, np.int64)
    new, cost = refine_labels(W, labels, k, d, max_iter)
    if not np.isfinite(cost) or np.array_equal(new, labels):
        return labels
    before = subspace.subspace_silhouette(subspace.affine_subspace_distances(W, labels, k, d), labels)
    after = subspace.subspace_silhouette(subspace.affine_subspace_distances(W, new, k, d), new)
    return new if after >= before else labels


# Members farther than these multiples of the median from their group's (d - 1)-dimensional
# fit are taken for the part that lifts it to d dimensions (release_captured).
_CAPTURE_FACTORS = (2.0, 4.0)


def release_captured(W, labels, k, d=3, max_iter=10):
    """labels, or a labelling of lower total distance where a group let go of a captured part.

    A flat body (a static background plane under a moving camera, section 8 of Costeira &
    Kanade) needs only d - 1 of its subspace's d directions; the spare one can take in a face
    of another body whose motion shares the rest (dependent motions share the camera's), and
    K-subspaces, moving one trajectory at a time against fixed subspaces, never lets it go:
    each moved alone fits the enlarged subspace best. Moved together they may fit better.
    For each group: its members far from its best (d - 1)-dimensional fit go to their nearest
    other group, then K-subspaces steps; the move stands when the total distance falls, the
    group left is flat (_flat: bodies that are not flat keep their parts), the subspace
    silhouette does not fall (as refine_if_better asks) and every group keeps d + 2 members.
    Measured on the moving-camera scene (seed 26, frame 25): 6.1 % of the features wrong,
    1.3 % after. Hand-written, as K-subspaces is.
    """
    labels = np.asarray(labels, np.int64)
    keep = labels >= 0
    D = subspace.affine_subspace_distances(W, labels, k, d)
    if k < 2 or not np.isfinite(D[:, keep]).all():
        return labels
    best, best_cost = labels, total_distance(D, labels)
    for g in range(k):
        members = np.flatnonzero(labels == g)
        if members.size < 2 * (d + 2) or _flat(W[:, members], d):
            continue                      # too small, or flat already: it holds nothing else
        Wg = W[:, members] - W[:, members].mean(axis=1, keepdims=True)
        U = np.linalg.svd(Wg, full_matrices=False)[0][:, :d - 1]
        r = np.sum((Wg - U @ (U.T @ Wg)) ** 2, axis=0)
        others = D.copy()
        others[g] = np.inf
        tried = set()
        for factor in _CAPTURE_FACTORS:
            far = r > factor * np.median(r)
            part = members[far]
            if not d + 2 <= part.size <= members.size // 2 or part.size in tried:
                continue
            if not _flat(W[:, members[~far]], d):
                continue                  # what stays is no plane: nothing was captured
            tried.add(part.size)
            moved = labels.copy()
            moved[part] = others[:, part].argmin(axis=0)
            if np.bincount(moved[keep], minlength=k).min() < d + 2:
                continue
            moved, cost = refine_labels(W, moved, k, d, max_iter)
            if cost < best_cost and _flat(W[:, moved == g], d):
                best, best_cost = moved, cost
    if best is labels:
        return labels
    before = subspace.subspace_silhouette(D, labels)
    after = subspace.subspace_silhouette(subspace.affine_subspace_distances(W, best, k, d), best)
    return best if after >= before else labels


# A group is flat when its d-th direction holds no more than this multiple of the energy of the
# next one (noise). Squared singular value ratios on the moving-camera scene: the background
# plane 1.2, the boxes 20-30; 2 and 4 let too few captures go there (seed 26 4.4 % wrong, 8: 2.2).
_FLAT_RATIO = 8.0


def _flat(Wg, d):
    """Whether trajectories Wg (2F x n) span d - 1 directions about their mean, not d."""
    if Wg.shape[1] <= d + 1:
        return False
    s = np.linalg.svd(Wg - Wg.mean(axis=1, keepdims=True), compute_uv=False)
    return s.size > d and s[d - 1] ** 2 <= _FLAT_RATIO * s[d] ** 2
