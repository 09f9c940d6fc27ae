"""Scores against ground truth: misclassification under the best label matching."""
import numpy as np
from scipy.optimize import linear_sum_assignment


def best_label_mapping(predicted, truth):
    """dict predicted label -> truth label maximising agreement (Hungarian method).

    Labels < 0 in predicted (outliers) are never mapped, nor a pair that shares no point: a
    true object none of whose points carry a label left over by the others (all unassigned,
    or taken by other objects' labels) is matched with none, rather than with a label it
    never had (which score_replay would count as an id switch).
    """
    predicted = np.asarray(predicted).ravel()
    truth = np.asarray(truth).ravel()
    pred_ids = np.unique(predicted[predicted >= 0])
    true_ids = np.unique(truth)
    if pred_ids.size == 0 or true_ids.size == 0:
        return {}
    pi = np.searchsorted(pred_ids, predicted[predicted >= 0])
    ti = np.searchsorted(true_ids, truth[predicted >= 0])
    counts = np.zeros((pred_ids.size, true_ids.size), dtype=np.int64)
    np.add.at(counts, (pi, ti), 1)
    rows, cols = linear_sum_assignment(-counts)
    return {int(pred_ids[r]): int(true_ids[c]) for r, c in zip(rows, cols) if counts[r, c] > 0}


def misclassification(predicted, truth):
    """Fraction of points whose label disagrees with truth under the best one-to-one matching.

    Points labelled -1 (outliers / not assigned) count as misclassified.
    """
    predicted = np.asarray(predicted).ravel()
    truth = np.asarray(truth).ravel()
    if predicted.shape != truth.shape:
        raise ValueError(f'{predicted.size} predicted labels for {truth.size} true ones')
    if truth.size == 0:
        return 0.0
    mapping = best_label_mapping(predicted, truth)
    mapped = np.array([mapping.get(int(p), np.iinfo(np.int64).min) for p in predicted])
    return float(np.mean(mapped != truth))
