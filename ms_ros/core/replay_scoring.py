"""Scores of a replay against ground truth: per-frame misclassification, id switches, pose errors.

Pure numpy: the caller (ms-replay) turns the recorded messages into arrays.
"""
from dataclasses import dataclass, field

import numpy as np

from ms_ros.core.metrics import best_label_mapping, misclassification

NO_OBJECT = 255  # /ground_truth/mask value of pixels on no object (DESIGN.md)
# Affine cameras see a rotation and its depth reversal alike (Costeira-Kanade sec. 2.2).
_DEPTH_FLIP = np.diag([1.0, 1.0, -1.0])


@dataclass
class ReplayFrame:
    """One labels message and the truth of its frame.

    pred: (N,) object ids of the features (-1 = unassigned); truth: (N,) true object of each
    (-1 = unknown: not on an object, or the id has no ground truth); est_poses: {object id: R
    (3, 3)} from /segmentation/poses; true_poses: (K, 3, 3), pose k of true object k.
    """
    stamp_ns: int
    pred: np.ndarray
    truth: np.ndarray
    est_poses: dict = field(default_factory=dict)
    true_poses: np.ndarray = None


def truth_from_mask(u, v, mask):
    """True object of features at pixels (u, v) from an id mask; -1 off-image or on no object."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    h, w = mask.shape[:2]
    finite = np.isfinite(u) & np.isfinite(v)
    ui = np.floor(np.where(finite, u, -1.0) + 0.5).astype(np.int64)
    vi = np.floor(np.where(finite, v, -1.0) + 0.5).astype(np.int64)
    inside = finite & (ui >= 0) & (vi >= 0) & (ui < w) & (vi < h)
    out = np.full(u.shape, -1, dtype=np.int64)
    ids = mask[vi[inside], ui[inside]].astype(np.int64)
    out[inside] = np.where(ids == NO_OBJECT, -1, ids)
    return out


def truth_from_labels(ids, truth_ids, truth_labels):
    """True object of each feature id from a ground-truth (id, label) table; -1 where absent."""
    ids = np.asarray(ids, dtype=np.int64)
    truth_ids = np.asarray(truth_ids, dtype=np.int64)
    truth_labels = np.asarray(truth_labels, dtype=np.int64)
    order = np.argsort(truth_ids, kind='stable')
    sorted_ids = truth_ids[order]
    pos = np.clip(np.searchsorted(sorted_ids, ids), 0, max(sorted_ids.size - 1, 0))
    out = np.full(ids.shape, -1, dtype=np.int64)
    if sorted_ids.size:
        hit = sorted_ids[pos] == ids
        out[hit] = truth_labels[order][pos[hit]]
    return out


def rotation_angle_deg(R):
    """Angle of rotation matrices (..., 3, 3) in degrees."""
    R = np.asarray(R, dtype=float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    # atan2 of sine and cosine: accurate near 0 deg, where arccos loses half the digits.
    axis = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return np.degrees(np.arctan2(np.linalg.norm(axis, axis=-1) / 2.0, c))


def relative_rotation_error_deg(Re0, Re1, Rt0, Rt1):
    """Error of the estimated rotation from frame 0 to 1 against the true one, in degrees.

    Relative rotations R1 R0^T do not depend on the object frame the factorization chose; the
    smaller of the errors of the estimate and its depth reversal is reported.
    """
    est = Re1 @ np.swapaxes(Re0, -1, -2)
    true = Rt1 @ np.swapaxes(Rt0, -1, -2)
    err = rotation_angle_deg(np.swapaxes(est, -1, -2) @ true)
    flipped = _DEPTH_FLIP @ est @ _DEPTH_FLIP
    return np.minimum(err, rotation_angle_deg(np.swapaxes(flipped, -1, -2) @ true))


def _summary(values):
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {'n': 0, 'mean': None, 'median': None, 'p90': None, 'max': None}
    return {'n': int(values.size), 'mean': float(values.mean()), 'median': float(np.median(values)),
            'p90': float(np.percentile(values, 90)), 'max': float(values.max())}


def score_replay(frames, pose_lag=5):
    """Scores of a sequence of ReplayFrame in time order.

    Returns {'frames_scored', 'misclassification' (mean over scored frames),
    'misclassification_median', 'misclassification_per_frame' [(stamp_ns, error)],
    'features_scored', 'id_switches', 'pose_error_deg' (summary of relative rotation errors
    over pose_lag frames), 'pose_lag'}. Features whose truth is -1 are not scored; features
    the segmenter left unassigned (-1) count as misclassified.
    """
    per_frame = []
    n_scored = 0
    id_switches = 0
    matched_pred = {}  # true object -> predicted id it was last matched with
    history = {}  # true object -> list of (frame index, pred id, R_est, R_true)
    pose_errors = []
    for index, fr in enumerate(frames):
        pred = np.asarray(fr.pred, dtype=np.int64)
        truth = np.asarray(fr.truth, dtype=np.int64)
        keep = truth >= 0
        if not np.any(keep):
            continue
        per_frame.append((int(fr.stamp_ns), misclassification(pred[keep], truth[keep])))
        n_scored += int(keep.sum())
        mapping = best_label_mapping(pred[keep], truth[keep])
        for p, t in mapping.items():
            if t in matched_pred and matched_pred[t] != p:
                id_switches += 1
            matched_pred[t] = p
            if fr.true_poses is None or p not in fr.est_poses or not 0 <= t < len(fr.true_poses):
                continue
            track = history.setdefault(t, [])
            track.append((index, p, np.asarray(fr.est_poses[p]), np.asarray(fr.true_poses[t])))
            for j, p0, Re0, Rt0 in reversed(track[:-1]):
                if index - j > pose_lag:
                    break
                if index - j == pose_lag and p0 == p:
                    pose_errors.append(float(relative_rotation_error_deg(
                        Re0, track[-1][2], Rt0, track[-1][3])))
                    break
            # Only the last pose_lag frames can still be a partner.
            del track[:-pose_lag - 1]
    errors = [e for _, e in per_frame]
    return {
        'frames_scored': len(per_frame),
        'misclassification': float(np.mean(errors)) if errors else None,
        'misclassification_median': float(np.median(errors)) if errors else None,
        'misclassification_per_frame': per_frame,
        'features_scored': n_scored,
        'id_switches': id_switches,
        'pose_error_deg': _summary(pose_errors),
        'pose_lag': int(pose_lag),
    }
