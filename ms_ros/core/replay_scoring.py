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


POSE_LAG = 30      # frames: the segmentation node's default window
MIN_POSE_LAG = 10  # shortest lag scored when no track is long enough for POSE_LAG


def frame_indices(stamps):
    """Frame number of each stamp (ns) on the stream's clock: dropped frames leave gaps."""
    stamps = np.asarray(stamps, dtype=np.int64)
    if stamps.size < 2:
        return np.zeros(stamps.size, np.int64)
    period = float(np.median(np.diff(np.unique(stamps))))
    return np.round((stamps - stamps.min()) / period).astype(np.int64)


def majority_truth(pred, truth):
    """{output id: the true object most of its features (with known truth) lie on}."""
    pred = np.asarray(pred, dtype=np.int64)
    truth = np.asarray(truth, dtype=np.int64)
    keep = (pred >= 0) & (truth >= 0)
    out = {}
    for p in np.unique(pred[keep]).tolist():
        out[p] = int(np.bincount(truth[keep & (pred == p)]).argmax())
    return out


def pose_track_errors(frames, lag=POSE_LAG, min_lag=MIN_POSE_LAG):
    """Relative-rotation errors over `lag` frames of every (true object, output id) track.

    An output id is matched to a true object by the majority of its features' truth; for each
    frame f of the track that has the frame g = f - L in the same track, the error is the
    geodesic angle between R_est(f) R_est(g)^T and R_true(f) R_true(g)^T (camera frame, so free
    of each estimate's object gauge). L = lag, or for a track too short for it the longest
    lag >= min_lag it has. The depth mirror of an affine camera is one choice per track: the
    mirror with the smaller median error. Returns {true object: [{'id', 'lag', 'errors'}]}.
    """
    index = frame_indices([fr.stamp_ns for fr in frames])
    tracks = {}   # (true, output id) -> {frame index: (R_est, R_true)}
    for i, fr in zip(index.tolist(), frames):
        if fr.true_poses is None or not fr.est_poses:
            continue
        for p, t in majority_truth(fr.pred, fr.truth).items():
            if p in fr.est_poses and 0 <= t < len(fr.true_poses):
                tracks.setdefault((t, p), {})[i] = (np.asarray(fr.est_poses[p], float),
                                                    np.asarray(fr.true_poses[t], float))
    out = {}
    for (t, p), track in sorted(tracks.items()):
        keys = np.array(sorted(track))
        L = min(int(lag), int(keys[-1] - keys[0]))
        if L < min_lag:
            continue
        pairs = [(g, f) for f, g in zip(keys.tolist(), (keys - L).tolist()) if g in track]
        if not pairs:
            continue
        Re0 = np.stack([track[g][0] for g, _ in pairs])
        Re1 = np.stack([track[f][0] for _, f in pairs])
        Rt0 = np.stack([track[g][1] for g, _ in pairs])
        Rt1 = np.stack([track[f][1] for _, f in pairs])
        est = Re1 @ np.swapaxes(Re0, -1, -2)
        true = Rt1 @ np.swapaxes(Rt0, -1, -2)
        err = rotation_angle_deg(np.swapaxes(est, -1, -2) @ true)
        mirrored = rotation_angle_deg(np.swapaxes(_DEPTH_FLIP @ est @ _DEPTH_FLIP, -1, -2) @ true)
        if np.median(mirrored) < np.median(err):
            err = mirrored
        out.setdefault(t, []).append({'id': int(p), 'lag': L, 'errors': err.tolist()})
    return out


def pose_error_summary(frames, lag=POSE_LAG, min_lag=MIN_POSE_LAG):
    """The pose score: summary over every pair, and per true object its median and tracks."""
    per_object = pose_track_errors(frames, lag, min_lag)
    summary = _summary([e for tracks in per_object.values() for tr in tracks for e in tr['errors']])
    summary['lag'] = int(lag)
    summary['per_object'] = []
    for t, tracks in sorted(per_object.items()):
        errors = [e for tr in tracks for e in tr['errors']]
        summary['per_object'].append({
            'true': int(t), 'ids': [tr['id'] for tr in tracks], 'lag': max(tr['lag'] for tr in tracks),
            'n': len(errors), 'median': float(np.median(errors)), 'max': float(np.max(errors))})
    return summary


def score_replay(frames, pose_lag=POSE_LAG, min_pose_lag=MIN_POSE_LAG):
    """Scores of a sequence of ReplayFrame in time order.

    Returns {'frames_scored', 'misclassification' (mean over scored frames),
    'misclassification_median', 'misclassification_per_frame' [(stamp_ns, error)],
    'features_scored', 'id_switches', 'pose_error_deg' (pose_error_summary: relative rotation
    errors over pose_lag frames, or >= min_pose_lag for short tracks, overall and per object),
    'pose_lag'}. Features whose truth is
    -1 are not scored; features the segmenter left unassigned (-1) count as misclassified.
    """
    per_frame = []
    n_scored = 0
    id_switches = 0
    matched_pred = {}  # true object -> predicted id it was last matched with
    for fr in frames:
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
    errors = [e for _, e in per_frame]
    return {
        'frames_scored': len(per_frame),
        'misclassification': float(np.mean(errors)) if errors else None,
        'misclassification_median': float(np.median(errors)) if errors else None,
        'misclassification_per_frame': per_frame,
        'features_scored': n_scored,
        'id_switches': id_switches,
        'pose_error_deg': pose_error_summary(frames, pose_lag, min_pose_lag),
        'pose_lag': int(pose_lag),
    }
