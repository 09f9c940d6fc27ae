"""Stable object ids across successive segmentations of a sliding window.

Each new segmentation labels 0..K-1 are matched to the object ids of the
previous ones by the Hungarian method on the number of feature ids they share.
Every feature remembers the object ids it had over the last `memory` updates,
so an object missed by one segmentation (merged, briefly occluded) gets its old
id back when it returns; unmatched labels get new ids that are never reused. A
feature born since the last segmentation votes for the id it was published with
frame by frame, if the caller passes those.
"""
import numpy as np
from scipy.optimize import linear_sum_assignment


class ObjectAssociator:
    """Map per-segmentation labels to stable object ids by maximum feature overlap (Hungarian method)."""

    def __init__(self, min_overlap=3, min_overlap_fraction=0.2, memory=30):
        self.min_overlap = int(min_overlap)
        self.min_overlap_fraction = float(min_overlap_fraction)
        self.memory = int(memory)
        self.reset()

    def reset(self):
        """Forget every object; ids handed out before stay retired."""
        self._feat = np.zeros(0, np.int64)     # sorted feature ids remembered
        self._obj = np.zeros(0, np.int64)      # their last stable object id
        self._age = np.zeros(0, np.int64)      # updates since each was last labelled
        if not hasattr(self, 'next_id'):
            self.next_id = 0

    def update(self, feature_ids, labels, published=None):
        """Stable object id for each feature of a new segmentation (labels < 0 stay -1).

        published: the object id each feature was last published with between segmentations
        (-1 none), or None. A feature no segmentation labelled yet (born since the last, and
        labelled frame by frame) votes for that id: the first tracks of an entering box shown
        under one id for frames must not hand the box a new one when the segmentation first
        holds them all (enter-leave images 185: 13 of its 16 tracks were new to the fit, and the
        3 it had held were too few a share to match).
        """
        feature_ids = np.asarray(feature_ids, np.int64).ravel()
        labels = np.asarray(labels, np.int64).ravel()
        if feature_ids.shape != labels.shape:
            raise ValueError(f'{feature_ids.size} feature ids for {labels.size} labels')
        out = np.full(labels.shape, -1, np.int64)
        valid = labels >= 0
        feats = feature_ids[valid]
        new_labels, lab_idx = np.unique(labels[valid], return_inverse=True)
        mem_feat, mem_obj, mem_age = self._feat, self._obj, self._age
        if published is not None:
            published = np.asarray(published, np.int64).ravel()[valid]
            add = (published >= 0) & ~np.isin(feats, self._feat)
            if add.any():
                mem_feat = np.concatenate([mem_feat, feats[add]])
                mem_obj = np.concatenate([mem_obj, published[add]])
                mem_age = np.concatenate([mem_age, np.zeros(int(add.sum()), np.int64)])
                order = np.argsort(mem_feat, kind='stable')
                mem_feat, mem_obj, mem_age = mem_feat[order], mem_obj[order], mem_age[order]
        mapping = {}
        if new_labels.size and mem_feat.size:
            # Every remembered (feature, object) pair of a feature labelled now votes for that object.
            lo = np.searchsorted(mem_feat, feats, side='left')
            hi = np.searchsorted(mem_feat, feats, side='right')
            reps = hi - lo
            rows = np.repeat(lab_idx, reps)
            pairs = np.repeat(lo - np.cumsum(reps) + reps, reps) + np.arange(reps.sum())
            old_ids, old_idx = np.unique(mem_obj[pairs], return_inverse=True)
            if old_ids.size:
                counts = np.zeros((new_labels.size, old_ids.size), np.int64)
                np.add.at(counts, (rows, old_idx), 1)
                # Recent memberships outweigh old ones; the count decides whether a match is real.
                weight = np.zeros(counts.shape)
                np.add.at(weight, (rows, old_idx), 0.5 ** mem_age[pairs])
                sizes = np.bincount(lab_idx, minlength=new_labels.size)
                r_idx, c_idx = linear_sum_assignment(-weight)
                for r, c in zip(r_idx, c_idx):
                    if counts[r, c] >= self.min_overlap and counts[r, c] >= self.min_overlap_fraction * sizes[r]:
                        mapping[int(new_labels[r])] = int(old_ids[c])
        stable = np.empty(new_labels.size, np.int64)
        for i, lab in enumerate(new_labels):
            if int(lab) in mapping:
                stable[i] = mapping[int(lab)]
            else:
                stable[i] = self.next_id
                self.next_id += 1
        if new_labels.size:
            out[valid] = stable[lab_idx]
        self._remember(feats, out[valid])
        return out

    def rename(self, old_id, new_id):
        """Remember every feature of object old_id as new_id (one object found to be another)."""
        self._obj[self._obj == int(old_id)] = int(new_id)
        self._keep_youngest(self._feat, self._obj, self._age)

    def lookup(self, feature_ids):
        """Most recent stable object id remembered for each feature id, -1 if none."""
        feature_ids = np.asarray(feature_ids, np.int64).ravel()
        out = np.full(feature_ids.shape, -1, np.int64)
        if self._feat.size == 0:
            return out
        # Pairs are sorted by feature then age: the first pair of a feature is its newest.
        pos = np.minimum(np.searchsorted(self._feat, feature_ids), self._feat.size - 1)
        hit = self._feat[pos] == feature_ids
        out[hit] = self._obj[pos[hit]]
        return out

    def _remember(self, feature_ids, object_ids):
        """Add the newest (feature, object) pairs, age the others, forget pairs older than memory."""
        age = self._age + 1
        feat = np.concatenate([feature_ids, self._feat])
        obj = np.concatenate([object_ids, self._obj])
        age = np.concatenate([np.zeros(feature_ids.size, np.int64), age])
        self._keep_youngest(feat, obj, age)

    def _keep_youngest(self, feat, obj, age):
        """Store one pair per (feature, object), the youngest, and none older than memory."""
        # lexsort keys: last is primary.
        order = np.lexsort((age, obj, feat))
        feat, obj, age = feat[order], obj[order], age[order]
        first = np.ones(feat.size, bool)
        first[1:] = (feat[1:] != feat[:-1]) | (obj[1:] != obj[:-1])
        keep = first & (age <= self.memory)
        feat, obj, age = feat[keep], obj[keep], age[keep]
        order = np.lexsort((age, feat))
        self._feat, self._obj, self._age = feat[order], obj[order], age[order]
