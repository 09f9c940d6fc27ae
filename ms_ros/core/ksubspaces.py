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
