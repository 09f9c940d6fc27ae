"""Online segmentation: a sliding window, a batch segmenter every k frames, labels and poses every frame.

The batch segmenter (any registry name) runs on the trajectories that lived
through enough of the window; between runs, and for features the last run did
not see, labels come from the current model: each object's affine motion
subspace (rank <= 4 with its translation, Costeira & Kanade 1998 section 2)
fitted on its members in the current window, and the nearest subspace over the
rows where the feature was observed. Object ids stay stable through
ObjectAssociator; poses come from recover_shape_and_motion on each object's
window trajectories (section 2.2; weak perspective by default, the tracker's sigma),
chained across windows per object id (ms_ros.core.pose_tracking) so that rotations of
different frames compare. With background=
'thread' or 'process' the batch fit runs beside the frames (the first one in line),
so the per-frame cost is the labelling alone.
"""
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from ms_ros.core import epipolar, ksubspaces, metric_fusion, subspace
from ms_ros.core.anchored_adjustment import adjust_kept_frames
from ms_ros.core.association import ObjectAssociator
from ms_ros.core.fit_process import FitProcess
from ms_ros.core.history_fit import affine_shape, history_motion, plane_history_motion
from ms_ros.core.reacquisition import LostTrackMemory
from ms_ros.core.pose_tracking import (CAMERA_MODELS, SIGMA_FLOOR, RotationChains, acceleration_level,
                                      depth_information, frame_projection, model_information,
                                      window_information, newest_pose, published_translations,
                                      shape_model, window_motion, window_sigma)
from ms_ros.core.registry import make_segmenter
from ms_ros.core.shape_motion import svd_by_gram
from ms_ros.core.rotation_filter import RotationFilter
from ms_ros.core.replay_scoring import relative_rotation_error_deg
from ms_ros.core.window import SlidingWindow, run_lengths

# A plane's window fit whose rotations misfit the published ones by more than this (mean squared
# Frobenius distance per common frame: 0.03 is about 5 deg rms; a fit on the same branch is at
# 0.002-0.005) took the other tilt branch over part of the window, and is set aside, but for at
# most _PLANE_HOLD_FRAMES frames in a row (then the chain follows the fits: they agree on it).
_PLANE_BRANCH_COST = 0.03
_PLANE_HOLD_FRAMES = 15
# Turn (deg) in one frame beyond a window fit's own that sets the fit aside (_jumps).
_POSE_JUMP_DEG = 5.0
_JUMP_RATE_FRAMES = 5
_JUMP_SPAN = 10
# Fits (and frames) the first labels wait at most for fits that agree on the object count.
_FIRST_MODEL_WAIT = 4
_FIRST_MODEL_WAIT_FRAMES = 15
# Angular acceleration std (rad/s^2) of the pose filter published for hiding objects only
# (OnlineSegmenter hiding_accel_std; see there).
HIDING_ACCEL_STD = 1.0
# Below this many members an object's subspace (mean + 3 directions) is not determined.
_MIN_MEMBERS = 5
# Fewest frames over which a new object and a hidden one are compared (_shares_motion).
_REJOIN_SPAN = 5
# How much better a new object must fit a hidden one than any other (_shares_motion). The far
# box of the occlusion scene coming back fits its old tracks at 0.73 / 0.91 / 0.83 noise and
# the near box at 1.40 / 1.03 / 1.24 (seeds 23, 6, 17); 1.5 lost 6 and 17 (offline 156 -> 158
# of 176 with 1.1 and the jump hold below, no run worse).
_REJOIN_MARGIN = 1.1
# Joint misfit (in noise units) of two track sets of one body: measured 0.5-0.9; two bodies
# 1.0-1.5 over 6-7 frames (the margin tells those apart), 3.4 over 20.
_REJOIN_MISFIT = 1.5
# A new object is clearly a hidden one coming back, by image velocity, when every other object's
# velocity is this many times farther from its own than the hidden one's last (plus the slack,
# px/frame: the frame-to-frame jitter of a median step). The occlusion scene's far box coming
# back after it was wholly hidden: 0.8-1.1 px/frame from its last velocity, 3.3-4.1 from the
# near box's (feature tracks, seeds 42, 45, 47).
_REJOIN_VELOCITY_MARGIN = 2.0
_REJOIN_VELOCITY_SLACK = 1.0
# A track joins an object between fits only if its image velocity is within this factor of the
# spread of the object's members' velocities about their neighbours' (plus its own step noise),
# plus the slack (px/frame), of the members' velocity near it (_moves_as, _velocity_field).
_VELOCITY_GATE_FACTOR = 2.0
_VELOCITY_GATE_SLACK = 1.0
# The members' velocity near a position (_velocity_field): the median of this many nearest,
# of those within _FIELD_CORE median absolute deviations of their median position.
_FIELD_NEIGHBOURS = 8
_FIELD_CORE = 3.0
# Share of its most tracks an object needs in view for its image footprint to be remembered.
_FOOTPRINT_SHARE = 0.8
# Tracks an object needs over a span for its rotation over that span (C-K section 2.2).
_POSE_MEMBERS = 6
# Points of a kept shape that pose a frame from the last published rotation (newest_pose's
# prior) while its object has fewer than _KEPT_FEW_TRACKS tracks in view: 3 fix a rotation,
# and the pose filter weighs what so few fix poorly by their information.
_KEPT_POSE_POINTS = 4
_KEPT_FEW_TRACKS = 20


@dataclass
class FrameLabels:
    """Result of one frame: current features, their stable object ids and the poses of those objects."""

    stamp: int
    ids: np.ndarray           # (M,) feature ids of the newest frame
    u: np.ndarray             # (M,)
    v: np.ndarray             # (M,)
    labels: np.ndarray        # (M,) stable object id, -1 = not assigned
    object_ids: np.ndarray    # (K,) ascending ids that appear in labels
    rotations: np.ndarray     # (K, 3, 3) at the newest frame
    translations: np.ndarray  # (K, 3)
    stats: dict = field(default_factory=dict)


def _nan_sigma(sigma):
    """Per-feature std for the segmenter: None when nothing was reported, gaps filled with the median."""
    known = np.isfinite(sigma)
    if not known.any():
        return None
    return np.where(known, sigma, np.median(sigma[known]))


BACKGROUND_MODES = (False, True, None, 'off', 'thread', 'process')


def _fit(factory, params, Xs, sigma, warm=None, tracks=None):
    """(labels, rank, seconds, order candidates, rigid splits, candidates checked, apart splits,
    moving-apart splits, robust drops) of one batch segmentation, or the exception it raised.

    warm: extra fit() arguments of a warm start (init_labels, init_rank; sim only). tracks:
    ((whole-window trajectories, pixel sigma) of the fitted features, candidate counts to
    check) for the epipolar check (perspective; _epipolar_outcome), else None: no rigid
    splits ({}), nothing checked (None). Apart splits: _split_apartness at the window's newest
    frame; moving-apart splits: _split_speeds over its last frames; robust drops:
    _robust_drops."""
    t0 = time.perf_counter()
    try:
        seg = factory(**params)
        seg.fit(Xs, sigma=sigma, **(warm or {}))
        W = np.concatenate([Xs[..., 0], Xs[..., 1]], axis=0)          # 2T x N, eq. 1
        labels = np.asarray(seg.labels_, np.int64)
        d = int(params.get('d', 3))                  # the fit's affine subspace dimension
        with subspace.shared_fits(W):
            labels = _refined(W, labels, int(labels.max()) + 1 if labels.size else 0, d)
            orders = _order_candidates(seg, W, sigma, d, warm_k=_warm_objects(warm))
            rigid, checked = {}, None
            if tracks is not None:
                labels, orders, rigid, checked = _epipolar_outcome(labels, orders, *tracks)
            apart = _split_apartness(orders, Xs[-1]) if orders else {}
            moving = _split_speeds(orders, Xs) if orders else {}
            robust = _robust_drops(orders, W, d)      # (its groups' fits mostly made above)
        return (labels, getattr(seg, 'rank_', None), time.perf_counter() - t0, orders, rigid, checked,
                apart, moving, robust)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError, RuntimeError) as exc:
        return exc


def _epipolar_outcome(labels, orders, tracks, near=None):
    """A fit's labels and order candidates checked on the exact two-view geometry
    (epipolar.WindowGeometry.reassign; a k-object cut less rigid than one merged from the
    k + 1 cut replaced by it, _one_body_merge), {k: whether going from k to k + 1 objects splits a
    group that is one rigid body by it} (_one_body_split, or the merge), and the candidate counts checked:
    those in `near` (the online order and its neighbours; None: all), as the order moves by
    one object at a time. Runs with the fit (in its worker)."""
    geometry = epipolar.WindowGeometry(*tracks)
    labels = geometry.reassign(labels)
    rigid, done = {}, set()
    if orders:
        counts = sorted(k for k in orders if k != 'noise')
        for k in counts:
            if k + 1 in orders:
                rigid[k] = _one_body_split(orders[k][0], orders[k + 1][0], geometry)
        orders = dict(orders)
        merged_counts = set()
        for k in counts:
            # Close to the camera the affine k-object cut can give part of one body to another
            # while the (k + 1)-object cut keeps that other whole and splits the first: the pair
            # of it one F explains, merged, is the better k-object cut (close-up seeds 41, 86).
            # Only for the steps the online order takes next (k + 1 in near).
            if not (k + 1 in orders and k >= 2 and (near is None or k + 1 in near)):
                continue
            share = geometry.accepted_share(orders[k][0])
            if share < 1.0 - _RIGID_MARGIN:
                merged = _one_body_merge(orders[k + 1][0], k + 1, geometry)
                if merged is not None and geometry.accepted_share(merged) > share + _RIGID_MARGIN:
                    orders[k] = (merged,) + tuple(orders[k][1:])
                    rigid[k] = True
                    merged_counts.add(k)
        for k in counts:
            if near is None or k in near:
                orders[k] = (geometry.reassign(orders[k][0]),) + tuple(orders[k][1:])
                done.add(k)
        n_fit = int(np.unique(labels[labels >= 0]).size)
        if n_fit in merged_counts:
            # The fit chose that count: its labels are the merged cut, reassigned.
            labels = orders[n_fit][0] if n_fit in done else geometry.reassign(orders[n_fit][0])
    return labels, orders, rigid, done


def _robust_drops(orders, W, d=3):
    """{k: the drop in total squared subspace distance from the k-object candidate to the
    (k + 1)-object one with the members that bent a group's subspace in either (up to 3 per
    group, subspace.bending_members) left out of both and of both's fits}, for the steps where
    some member did (complete W only, else {}). Left out too: the one or two tracks that carry
    most of the step's drop (_carrying_members).

    Those of the k-object candidate too (session 34): in occlusion 199 a hidden box's last
    three tracks bent the near box's group in a poor 2-object cut, and the 3-object cut that
    put them with 29 of the near box's tracks gained 14.6 (bar 3) over it; judged without them,
    nothing (5.28 % with 2 switches -> 1.39 %). An object has 2 _MIN_MEMBERS tracks at least,
    so that its own tracks carry its gain without three of them. The cost: an entering box's first
    tracks that bent the merged group slow its first split (enter-leave 197, first model two
    objects for 6 frames: 0.27 -> 1.83 %).

    A few tracks of another motion in a group swing its subspace, so that all its members fit
    it worse, and a split that moves them (or a flat face that takes them in its spare
    direction) gains what they cost: in enter-leave images 176 the staying box with one
    entering-box track split into a face (with the track) and the rest on gains of 15-29
    over frames 15-21. Such gains are no object's (_window_order)."""
    if not orders or not np.isfinite(W).all():
        return {}
    counts = sorted(k for k in orders if k != 'noise')
    bent = {}
    for k in counts:
        labels = orders[k][0]
        bent[k] = np.zeros(labels.size, bool)
        for j in range(k):
            bent[k][subspace.bending_members(W, labels == j, d, most=3)] = True

    def total(k, leave_out):
        labels = np.where(leave_out, -1, orders[k][0])
        return subspace.total_distance(subspace.affine_subspace_distances(W, labels, k, d), labels)

    out = {}
    for k in counts:
        if k + 1 not in orders:
            continue
        leave_out = bent[k] | bent[k + 1] | _carrying_members(W, orders[k][0], orders[k + 1][0], k, d)
        if leave_out.any():
            out[k] = total(k, leave_out) - total(k + 1, leave_out)
    return out


# Share of a step's drop that its one or two most gaining tracks may carry before they are
# left out of the step's robust drop (_carrying_members).
_CARRY_SHARE = 0.5


def _carrying_members(W, coarse, fine, k, d=3, most=2):
    """Mask of the `most` tracks that gain most from the k-object labelling `coarse` to the
    (k + 1)-object `fine`, when together they carry more than _CARRY_SHARE of its drop in total
    squared subspace distance (else none).

    A gross track (a hidden box's last one, dragged along an occluding edge) costs hundreds of
    px^2 in any group of the body it lies among, and a few members of that body cut off with it
    fit it exactly (a group of 13: too few for bending_members, which needs BENDING_GROUP): in
    occlusion images 193 the near box alone split in three on a gain of 38 (bar 3), one track
    carrying 56 % of it. A split of another body spreads its drop over all that body's tracks."""
    out = np.zeros(coarse.size, bool)
    Dc = subspace.affine_subspace_distances(W, coarse, k, d)
    Df = subspace.affine_subspace_distances(W, fine, k + 1, d)
    both = np.flatnonzero((coarse >= 0) & (fine >= 0))
    drop = Dc[coarse[both], both] - Df[fine[both], both]
    total = float(drop.sum())
    if not np.isfinite(total) or total <= 0:
        return out
    top = np.argsort(drop)[::-1][:most]
    if drop[top].sum() > _CARRY_SHARE * total:
        out[both[top]] = True
    return out


def _split_halves(orders, values):
    """(k, [values of the two halves]) for each k whose (k + 1)-object candidate splits one group
    of the k-object one: the rows of `values` (N, ...) of the split group's two halves, each of
    at least 2 tracks and finite."""
    for k in [k for k in orders if k != 'noise' and k + 1 in orders]:
        fine = orders[k + 1][0]
        parent, parent_of = _split_parent(orders[k][0], fine, k + 1)
        if parent is None:
            continue
        halves = [values[fine == g] for g in np.flatnonzero(parent_of == parent)[:2]]
        if min(len(h) for h in halves) >= 2 and all(np.isfinite(h).all() for h in halves):
            yield k, halves


# Fewest tracks of each part of a group that _apart_split_start splits.
_APART_PART = 8


def _apart_split_start(W, labels, k):
    """k + 1 group labels with the group of `labels` whose tracks fall into two parts far
    apart at the window's newest frame (no track of one within _APART_GAP of the group's median
    nearest-neighbour spacing of the other: connected components of that neighbourhood, the
    largest against the rest, each of _APART_PART tracks or more) split there; None if no group
    does. The group with the widest such gap is split."""
    T = W.shape[0] // 2
    P = np.column_stack([W[T - 1], W[2 * T - 1]])
    best = None
    for j in range(k):
        members = np.flatnonzero(labels == j)
        if members.size < 2 * _APART_PART:
            continue
        tree = cKDTree(P[members])
        spacing = float(np.median(tree.query(P[members], k=2)[0][:, 1]))
        if not spacing > 0:
            continue
        pairs = tree.query_pairs(_APART_GAP * spacing, output_type='ndarray')
        graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                        shape=(members.size, members.size))
        n, comp = scipy.sparse.csgraph.connected_components(graph, directed=False)
        if n < 2:
            continue
        largest = np.bincount(comp).argmax()
        part = comp == largest
        if min(part.sum(), (~part).sum()) < _APART_PART:
            continue
        gap = float(cKDTree(P[members[part]]).query(P[members[~part]])[0].min()) / spacing
        if best is None or gap > best[0]:
            best = (gap, members[~part])
    if best is None:
        return None
    out = labels.copy()
    out[best[1]] = k
    return out


def _split_apartness(orders, P):
    """{k: how far apart in the image lie the two halves of the group that the (k + 1)-object
    candidate splits from the k-object one}: the gap between their nearest tracks, in units of
    the tracks' own median spacing to their nearest neighbour (the larger of the two halves'),
    at the positions P (N, 2) of the window's newest frame."""
    out = {}
    for k, halves in _split_halves(orders, P):
        trees = [cKDTree(h) for h in halves]
        spacing = max(float(np.median(t.query(h, k=2)[0][:, 1])) for t, h in zip(trees, halves))
        out[k] = float(trees[0].query(halves[1])[0].min()) / max(spacing, 1e-9)
    return out


def _split_speeds(orders, Xs, steps=3):
    """{k: how far apart the two halves of the group that the (k + 1)-object candidate splits
    from the k-object one move in the image}: the distance between their median velocities
    over the window's last `steps` frames, over the sum of their 90th-percentile spreads along
    it plus half a pixel a frame."""
    out = {}
    for k, halves in _split_halves(orders, (Xs[-1] - Xs[-1 - steps]) / steps):
        m = [np.median(h, axis=0) for h in halves]
        gap = float(np.linalg.norm(m[1] - m[0]))
        d = (m[1] - m[0]) / max(gap, 1e-9)
        spread = sum(float(np.percentile(np.abs((h - c) @ d), 90)) for h, c in zip(halves, m))
        out[k] = gap / (spread + 0.5)
    return out


def _one_body_split(coarse, fine, geometry):
    """Whether the fine labelling splits a coarse group that its epipolar geometry shows to be
    one rigid body (epipolar.WindowGeometry.one_body, over the fit's features). Under
    perspective the affine model's misfit splits near bodies; the exact geometry does not.
    Never for a split of one group: no other group gives the test its power."""
    k = int(fine.max()) + 1 if fine.size else 0
    if k < 3 or int(coarse.max()) + 2 != k:
        return False
    parent, _ = _split_parent(coarse, fine, k)
    if parent is None:
        return False
    others = [coarse == g for g in np.unique(coarse[coarse >= 0]) if g != parent]
    return bool(geometry.one_body(coarse == parent, others))


# Two bodies that move alike over a window (enter-leave's entering and leaving boxes drift the
# same way) gain hardly more from their split than noise does (2-3, the bar 3), but lie apart in
# the image, as a split of one body by noise does not: over 12 scenes x 6 seeds of feature tracks
# (in line), of 5831 window splits of one body 17 had halves 3 or more spacings apart and none
# of those gained 2; the entering / leaving splits lie 45-70 apart. Such a split needs
# _APART_BAR of the bar.
_APART_GAP = 10.0
_APART_BAR = 2.0 / 3.0
# A still body's tracks fit a moving one's affine subspace over a short window nearly as well as
# their own (a large lever arm stands in for not moving): the occlusion scene's far box coming
# back from behind the near one, split off from it, gains 0.9-1.9 over 11-13 frames against the
# bar of 3. Their image velocities, 0 against 4 px/frame, are far apart, as those of two halves
# of one body are not (_split_speeds: that split 3.2-3.4, the two boxes' 1.9-2.8 while both were
# in view, splits of one box in the same windows 0.0-0.5). Such a split needs _SPEED_BAR of the
# bar. (Occlusion features 171 at fit lag 3: 5.6 -> 1.8 %.)
_SPEED_SEP = 1.5
_SPEED_BAR = 1.0 / 3.0

# A k-object cut is replaced by one merged from the (k + 1)-object cut (_one_body_merge) only
# when that raises the share of tracks their own group's F accepts by more than this; and the
# merge is not tried on a cut whose groups are that close to rigid already (it costs a RANSAC
# per frame pair and pair of groups: fit time on close-ups 37 -> 65 ms median when always tried,
# 37 with this gate).
_RIGID_MARGIN = 0.02


def _one_body_merge(fine, k, geometry):
    """The (k - 1)-group labelling made from the k-group `fine` by merging the one pair of its
    groups that the epipolar geometry shows to be one rigid body (WindowGeometry.one_body
    against the other groups), None when no pair, or more than one, is."""
    groups = [fine == g for g in range(k)]
    found = None
    for a in range(k):
        for b in range(a + 1, k):
            if geometry.one_body(groups[a] | groups[b], [groups[g] for g in range(k) if g not in (a, b)]):
                if found is not None:
                    return None
                found = (a, b)
    return None if found is None else _merged(fine, *found)


def _refined(W, labels, k, d=3, release=True):
    """k-group labels after K-subspaces steps (ms_ros.core.ksubspaces) when W is complete,
    and (release) with the part of another body a flat group captured let go."""
    if k < 2 or not np.isfinite(W).all():
        return labels
    d = min(d, W.shape[0] - 1)
    labels = ksubspaces.refine_if_better(W, labels, k, d=d)
    return ksubspaces.release_captured(W, labels, k, d=d) if release else labels


# Fits in which a new first model's object count still follows each window (_first_model_grace):
# with a fit every frame, order_persistence frames hold more than these.
_GRACE_FITS = 3


# A k-object cut that lowers the fit by less than this share of what k + 1 objects lower it
# further is taken for a poor spectral cut (_order_candidates): 0.1 and 0.25 mended fewer
# windows, and the merge replaces a cut only when it fits better.
_POOR_CUT = 0.5
# A cut whose refinement fits below this share of its residual was poor (_mended_residual).
_MENDED_CUT = 0.25


def _warm_objects(warm):
    """Number of objects in a warm start's labels (0 without one)."""
    init = None if not warm else warm.get('init_labels')
    return 0 if init is None else int(np.unique(init[init >= 0]).size)


def _order_candidates(seg, W, sigma=None, d=3, warm_k=0):
    """{k: (labels, mean squared subspace distance, silhouette, (k,) group distances, (k,) split
    gains, distance to split from)}.

    One entry per object count the fit tried, and 'noise': the squared distance the tracker's
    sigma alone gives a trajectory of the window (2T sigma^2, median sigma; 0 if unknown).
    Split gains (_split_gains): of the groups that the step from k - 1 objects leaves whole,
    None for the smallest k or when no group is split in two. The distance to split from is the
    one a step to k + 1 objects is judged against (_mended_residual): at most the distance.

    Only from a segmenter that estimated n and exposes candidates_ and residuals_ (sim); None
    otherwise. The online layer chooses the model order from these over successive windows.
    warm_k: objects of the fit's warm start (see _best_merge).
    """
    cands = getattr(seg, 'candidates_', None)
    rss = getattr(seg, 'residuals_', None)
    if not cands or not rss:
        return None
    N = W.shape[1]
    complete = np.isfinite(W).all()
    labs, resid, sils, mended = {}, {}, {}, {}
    for k, cand in sorted(cands.items()):
        labels = np.asarray(cand[1], np.int64)
        if k in rss and labels.shape == (N,) and np.isfinite(cand[0]):
            # (Letting go of captured parts only for the count of the warm start, whose labels
            # carry a capture from window to window: a third of the cost.)
            labs[int(k)] = _refined(W, labels, int(k), d, release=warm_k in (0, int(k)))
            resid[int(k)], sils[int(k)] = float(rss[k]), float(cand[0])
            mended[int(k)] = _mended_residual(resid[int(k)], W, labels, labs[int(k)], int(k), d)
    merges = {}

    def merged_for(k):
        # Two of the k + 1 groups merged, standing for k objects (each merge computed once:
        # labs[k + 1] is not replaced before both rules below have asked for it).
        if k not in merges:
            merges[k] = _best_merge(W, labs[k + 1], k + 1, d, release=warm_k in (0, k))
        return merges[k]

    k = int(warm_k)
    if complete and k - 1 >= 2 and k in labs and k - 1 in labs:
        # A warm start narrows the rank scan to its own rank per object, where the spectral cut
        # for one object fewer can be poor, and an object split in two by a first short window
        # then stays split: the split is judged against that poor cut. When two of the k
        # objects merged (and refined) fit at least as well as all k, the k-th explains nothing.
        merged = merged_for(k - 1)
        if merged is not None and merged[1] <= min(resid[k], resid[k - 1]):
            labs[k - 1], resid[k - 1], sils[k - 1] = merged
            mended.pop(k - 1, None)                  # (already refined)
    if complete:
        for k in sorted(labs):
            if (k - 1 in labs and k + 1 in labs
                    and resid[k - 1] - resid[k] < _POOR_CUT * (resid[k] - resid[k + 1])):
                # The spectral cut for k objects fits hardly better than k - 1 (it split the
                # wrong group: two bodies whose motions are nearly dependent, a static
                # background and a slowly turning box, stay joined), while k + 1 gains much
                # more (it separates them): two of those k + 1 groups merged then stand for k.
                merged = merged_for(k)
                if merged is not None and merged[1] < resid[k]:
                    labs[k], resid[k], sils[k] = merged
                    mended.pop(k, None)
    k = int(warm_k)
    if complete and k >= 2 and k in labs and k + 1 in labs:
        # K-subspaces stops in the local minimum its start leads to, and the warm start carries
        # that minimum from window to window: the cut for one object more, two of its groups
        # merged, is another start for the warm start's count.
        start = merges[k][0] if merges.get(k) is not None else _merge_start(W, labs[k + 1], k + 1, d)
        if start is not None and _fits_better(W, labs[k], start, k, d):
            labs[k] = start
    if complete:
        for k in sorted(labs):
            if k + 1 not in labs:
                continue
            # Two bodies that move alike over a short window (an entering box and a leaving
            # one drifting the same way) are one group to the spectral cut, whose cut for one
            # object more splits off a few tracks of either instead: the group's two parts far
            # apart in the image are another start for that cut.
            start = _apart_split_start(W, labs[k], k)
            if start is not None:
                start = _refined(W, start, k + 1, d)
                if _fits_better(W, labs[k + 1], start, k + 1, d):
                    labs[k + 1], resid[k + 1], D = _scored(W, start, k + 1, d)
                    sils[k + 1] = float(subspace.subspace_silhouette(D, start))
                    mended.pop(k + 1, None)
    out = {}
    for k in sorted(labs):
        labels = labs[k]
        splits = None
        if complete and k - 1 in out:
            # Only the groups that the step from k - 1 objects leaves whole are compared.
            parent, parent_of = _split_parent(out[k - 1][0], labels, int(k))
            if parent is not None:
                splits = _split_gains(W, labels, int(k), d=d, groups=np.flatnonzero(parent_of != parent))
        out[k] = (labels, resid[k], sils[k], _group_residuals(W, labels, k, d) if complete else None,
                  splits, min(resid[k], mended.get(k, np.inf)))
    if not out:
        return None
    if complete and 1 not in out and N >= _MIN_MEMBERS:
        # One object too, so that the order can fall to one when all but one body left the
        # view (the shape interaction matrix of one body whose motion is degenerate over a
        # short window shows blocks, and the fit then proposes no single-object candidate).
        ones = np.zeros(N, np.int64)
        groups = _group_residuals(W, ones, 1, d)
        out[1] = (ones, float(groups[0]), 0.0, groups, None, float(groups[0]))
    out['noise'] = 0.0 if sigma is None else float(W.shape[0] * np.median(sigma) ** 2)
    return out


def _mended_residual(rss, W, labels, refined, k, d=3):
    """The mean squared subspace distance a step from this k-object candidate to k + 1 is judged
    against: the fit's own (rss, of its spectral cut) unless the refinement mended a poor cut
    (fits under _MENDED_CUT of rss), then the refined labels'.

    A cut that left whole parts of a body in the wrong group fits many times worse than its
    refinement, and the step to k + 1 objects then gains what the refinement did: two-bodies
    images seed 58's first model split a box on a 2 -> 3 gain of 26 against the bar of 3 (the
    2-object cut at 0.80 px^2 a track, refined 0.06; refined, the gain is 1). Only the k side
    of a gain takes it, so it can only ever lower one: mended k + 1 cuts as the other side let
    enter-leave images seed 17's first model over-split (0.07-0.32 of their own residual).
    Refining a good cut gains a few per cent, and the order bars were set on the fits' own
    residuals, so those stay.
    """
    if refined is labels:
        return rss
    n = int(np.count_nonzero(refined >= 0))
    if not n or not np.isfinite(W).all():
        return rss
    fitted = subspace.total_distance(subspace.affine_subspace_distances(W, refined, k, d), refined) / n
    return fitted if fitted < _MENDED_CUT * rss else rss


def _merged(labels, a, b):
    """`labels` with group b merged into group a (a < b) and the groups above b renumbered."""
    merged = np.where(labels == b, a, labels)
    return np.where(merged > b, merged - 1, merged)


def _pair_merges(labels, k):
    """Every (k - 1)-group labelling made from the k-group `labels` by merging two groups."""
    for a in range(k):
        for b in range(a + 1, k):
            yield _merged(labels, a, b)


def _merge_start(W, labels, k, d=3):
    """(k - 1)-group labels from the k-group `labels`: each pair of groups merged and refined
    (K-subspaces steps), the lowest total distance (None if no pair refines)."""
    best = None
    for merged in _pair_merges(labels, k):
        lab, total = ksubspaces.refine_labels(W, merged, k - 1, d)
        if np.isfinite(total) and (best is None or total < best[1]):
            best = (lab, total)
    return None if best is None else best[0]


def _fits_better(W, labels, start, k, d=3):
    """Whether the k-group labelling `start` fits W with a lower total subspace distance than
    `labels` and no lower subspace silhouette (as ksubspaces.refine_if_better asks: the
    distance alone lets a flat body's spare direction take another's tracks)."""
    if start.shape != labels.shape or np.array_equal(start, labels):
        return False
    D, D_s = (subspace.affine_subspace_distances(W, lab, k, d) for lab in (labels, start))
    return (subspace.total_distance(D_s, start) < subspace.total_distance(D, labels)
            and subspace.subspace_silhouette(D_s, start) >= subspace.subspace_silhouette(D, labels))


def _best_merge(W, labels, k, d=3, release=True):
    """(labels, mean squared subspace distance, subspace silhouette) of the best k - 1 group
    labelling made by merging two of the k groups and refining (K-subspaces; release: letting
    go of captured parts, _refined); None if none is."""
    best = None
    for merged in _pair_merges(labels, k):
        # (Only the best merge lets go of a captured part, below: the search stays cheap.)
        cand = _scored(W, _refined(W, merged, k - 1, d, release=False), k - 1, d)
        if np.isfinite(cand[1]) and (best is None or cand[1] < best[1]):
            best = cand
    if best is None:
        return None
    if release:
        released = ksubspaces.release_captured(W, best[0], k - 1, min(d, W.shape[0] - 1))
        if released is not best[0]:
            best = _scored(W, released, k - 1, d)
    merged, rss, D = best
    return merged, rss, float(subspace.subspace_silhouette(D, merged))


def _scored(W, labels, k, d=3):
    """(labels, mean squared subspace distance, distances (k, N)) of a k-group labelling."""
    D = subspace.affine_subspace_distances(W, labels, k, d)
    n = int(np.count_nonzero(labels >= 0))
    return labels, subspace.total_distance(D, labels) / n if n else np.inf, D


def _affine_basis(Wk, d, noise_floor):
    """(mean (2T,), basis (2T, d), noise) of trajectories Wk (2T, n): their d-dimensional affine
    subspace and the residual std its own members leave (not below noise_floor)."""
    mean = Wk.mean(axis=1)
    # The d leading directions and the energy of the rest (per frame, per object: by the
    # smaller Gram matrix, several times cheaper than a full SVD).
    s, U = svd_by_gram(Wk - mean[:, None], top=d)
    d = min(d, U.shape[1])
    resid = np.sqrt(np.sum(s[d:] ** 2) / max((Wk.shape[0] - d) * (Wk.shape[1] - d - 1), 1))
    return mean, U[:, :d], max(resid, noise_floor)


def _group_residuals(W, labels, k, d=3):
    """(k,) mean squared distance of each group's trajectories to the group's own d-dimensional affine subspace."""
    out = np.full(k, np.inf)
    for g in range(k):
        Wg = W[:, labels == g]
        if Wg.shape[1] < _MIN_MEMBERS:
            continue
        s = np.linalg.svd(Wg - Wg.mean(axis=1, keepdims=True), compute_uv=False)
        out[g] = float(np.sum(s[d:] ** 2) / Wg.shape[1])
    return out


def _refined_distance(candidate, k):
    """Mean squared subspace distance of a k-object order candidate's (refined) labels, from its
    group distances (_group_residuals); inf without them or when a group is too small to have one."""
    labels, groups = candidate[0], candidate[3]
    if groups is None or not np.all(np.isfinite(groups)):
        return np.inf
    sizes = np.bincount(labels[labels >= 0], minlength=k)
    return float(np.sum(groups * sizes) / max(int(sizes.sum()), 1))


def _split_parent(coarse, fine, k):
    """(parent, parent_of): the coarse group that the k-group fine labelling splits in two (None if
    none does) and the coarse group holding most of each fine group's members."""
    keep = (coarse >= 0) & (fine >= 0)
    table = np.zeros((k - 1, k), np.int64)
    np.add.at(table, (coarse[keep], fine[keep]), 1)
    parent_of = table.argmax(axis=0)
    parents, counts = np.unique(parent_of, return_counts=True)
    if not (counts == 2).any():
        return None, parent_of
    return int(parents[np.argmax(counts)]), parent_of


def _split_gains(W, labels, k, d=3, n_iter=3, groups=None):
    """(k,) drop of each group's total squared subspace distance when the group alone is split in two.

    The split is K-subspaces (as in ms_ros.core.ksubspaces) from two starts: the halves of the
    image along the group's long axis, and the sign of the group's first residual direction. A
    rigid body that the affine camera fits leaves only noise to gain; under strong perspective a
    body gains from a split too, and by as much as a wrong split of another body (see
    OnlineSegmenter._mismatch_split). groups: only these groups (the others stay 0).
    """
    out = np.zeros(k)
    T = W.shape[0] // 2
    for g in range(k) if groups is None else groups:
        Wg = W[:, labels == g]
        if Wg.shape[1] < 2 * (d + 2) + 2:
            continue
        C = Wg - Wg.mean(axis=1, keepdims=True)
        _, s, Vt = np.linalg.svd(C, full_matrices=False)
        base = float(np.sum(s[d:] ** 2))
        uv = np.column_stack([Wg[T - 1], Wg[-1]])                 # newest frame (u, v)
        uv = uv - uv.mean(axis=0)
        starts = [uv @ np.linalg.svd(uv, full_matrices=False)[2][0]]
        if Vt.shape[0] > d:
            starts.append(Vt[d])
        for score in starts:
            # K-subspaces from this two-way start; the total distance only falls step by step.
            side = (score > np.median(score)).astype(np.int64)
            _, total = ksubspaces.refine_labels(Wg, side, 2, d, max_iter=n_iter - 1)
            out[g] = max(out[g], base - total)
    return out


# Share of a cached shape's tracks in view that another object now holds beyond which the shape
# is dropped (_foreign_share), and the fewest such tracks that count.
_FOREIGN_SHARE = 0.1
_FOREIGN_MIN = 3


def _in_plane_aspect(shape):
    """Ratio of the second to the first singular value of a plane's centred shape (3, P), NaN columns left out."""
    S = shape[:, np.isfinite(shape).all(axis=0)]
    if S.shape[1] < 3:
        return 0.0
    s = np.linalg.svd(S - S.mean(axis=1, keepdims=True), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def _standing_history_fit(over, span, motion):
    """(rotations, published translations, fit) of a fit over the pose history (the answer of
    history_motion or plane_history_motion: (fit, rows) or None) when it spans more than the
    window fit's `span` frames, reprojects within _HISTORY_RESIDUAL of that fit `motion` and
    is finite; else None."""
    if over is None:
        return None
    fit, rows = over
    if rows.size <= span or not fit.residual <= _HISTORY_RESIDUAL * motion.residual + SIGMA_FLOOR:
        return None
    t = published_translations(fit)
    if not (np.all(np.isfinite(fit.rotations)) and np.all(np.isfinite(t))):
        return None
    return fit.rotations, t, fit


def _foreign_share(model, ids, labels, obj):
    """Share of the cached shape's tracks in view (ids, labels: the newest frame's) that another
    object holds; 0 with fewer than _FOREIGN_MIN of them."""
    in_view = np.isin(ids, model.ids)
    foreign = int(np.count_nonzero(in_view & (labels >= 0) & (labels != obj)))
    return foreign / max(int(in_view.sum()), 1) if foreign >= _FOREIGN_MIN else 0.0


def _fit_by_name(method, params, Xs, sigma, warm=None, tracks=None):
    return _fit(lambda **p: make_segmenter(method, **p), params, Xs, sigma, warm, tracks)


def _prime_method(method):
    """Import the method and fit a tiny two-object problem, so the first real fit pays no import."""
    from ms_ros.core.registry import segmenter_class
    segmenter_class(method)
    rng = np.random.default_rng(0)
    Xs = np.concatenate([rng.normal(size=(12, 1, 2)) * rng.normal(size=(1, 20, 2)) + k * 5.0
                         for k in range(2)], axis=1)
    try:
        _fit_by_name(method, {'n_objects': 2}, Xs, None)
    except Exception:      # priming is best effort: a real fit reports its own errors
        pass




# Share of the features in view whose tracks the segmented span covers (coverage=0: by camera).
_AFFINE_COVERAGE = 0.7
_PERSPECTIVE_COVERAGE = 0.8
# Nor may the span leave out more than half of one object's features in view (an object whose
# tracks are mostly young, as an entering one's are, would drop out of the fit).
_OBJECT_COVERAGE = 0.5
# Frames a track an object holds far off its spatial core must have been seen to count
# towards that coverage on its own (_segment): at 8, the first tracks of an entering box, all
# born in one frame, set the span to 8 frames, over which it moved as the box leaving did
# (enter-leave images 140 at fit lag 3: 0.56 -> 3.69 % and a switch).
_OFF_CORE_FRAMES = 10
# Largest angle, degrees, between a longer span's and the window's own turn over the window for
# the longer span to replace it (a wrong tilt branch of a plane is off by tens of degrees).
_LONG_AGREEMENT_DEG = 10.0
# A window fit over fewer than these shares of the frames, or of the tracks, of the fit a cached
# shape came from does not replace it while the shape still poses the object's features.
_WEAKER_SPAN = 0.5
_WEAKER_TRACKS = 0.8
# An object that lost this share of the most features it had in view over the last F frames is
# being hidden (or is leaving): only then may its cached shape outlast the window fits.
_HIDING = 0.2
# A general window fit whose tracks show depth less than this share of what the cached shape's
# did (depth_information) does not replace the shape while it poses the object. Offline check
# (occlusion, enter-leave): 1.0 passes 9 of 20, 0.8 11, 0.6 10 (chosen on those seeds).
_WEAKER_DEPTH = 0.8
# A general fit whose tracks show this many times the depth information of the cached shape's is
# not weaker for having fewer tracks (_weaker_than).
_STRONGER_DEPTH = 1.25
# Frames of known pose a new track needs before a kept shape takes its 3-D point.
_EXTEND_FRAMES = 8
# Std of a hiding object's angular acceleration, rad/frame^2, in the adjustment of its frames
# (adjust_kept_frames): the prior that carries its pose while few of its points are in view.
# It is _KEPT_ACCEL_FACTOR times the acceleration the object showed in its published rotations
# before it hid (acceleration_level), within [_KEPT_ACCEL_MIN, _KEPT_ACCEL_MAX]; _KEPT_ACCEL_MAX
# when that history is too short. Measured levels: the scenes' boxes 3-6e-4 (1.6-3.5e-3 where
# their window fits were poor), test_online's wobbling bodies 7-9e-3. A fixed std had to serve
# both: offline (enter-leave, occlusion, 22 seeds), passes 34 at 0.01, 35 at 0.002, 37 at 0.001
# and 0.0005, while the wobbling bodies went 0.5-0.8 -> 2.1-3.2 deg at 0.002. Factor 1 rather
# than 2: a leaving box posed from its last 7-17 points on one face turned 0.4-0.6 deg a frame
# about the image's vertical where it turned 0.15 (enter-leave features 248, fits 3 frames late:
# 3.2 -> 2.2 deg); over 64 feature and 24 image runs of those scenes and 24 more of new seeds
# otherwise within 0.2 deg either way.
_KEPT_ACCEL_FACTOR = 1.0
_KEPT_ACCEL_MIN = 5e-4
_KEPT_ACCEL_MAX = 0.01
# During the first model's grace, a window shorter than this share of the longest span fitted
# since the first model adds no object without the votes of later fits.
_GRACE_SPAN = 0.75
# Under perspective, nor does a window of fewer frames than this: over 8 frames the epipolar
# check has no power, and the affine misfit of near boxes splits them (close-up features 117 at
# --fit-lag 2: a box split by 8-frame windows from frame 13, 7.4 % and 6.7 switches per 100).
_GRACE_PERSPECTIVE_SPAN = 12
# A fit over the pose history (_over_history) replaces the window's unless it reprojects worse
# than this many times the window fit's rms error (plus SIGMA_FLOOR).
_HISTORY_RESIDUAL = 1.5
# A track a plane had over this many frames of the pose history enters its fit there
# (_history_tracks): fewer frames add little to the shape and much to its rows' noise.
_PAST_TRACK_FRAMES = 10
# ... and only a plane whose window shape is wider than this fraction of its length (the ratio
# of its in-plane singular values): a strip may be a thin body whose window cannot see its
# thickness, better fitted over its longest span (_long_window). Planar-linear images: the rod
# 0.09-0.12 (its history fits 2.1 -> 5.1 deg on seed 156), the plane 0.54-0.86; transparent's
# plane 0.17-0.81, median 0.57-0.64.
_PLANE_MIN_ASPECT = 0.3


def _labels_of(sorted_ids, labels, feature_ids):
    """labels[i] of each of feature_ids found in sorted_ids (ascending), -1 for the others."""
    if sorted_ids.size == 0:
        return np.full(np.shape(feature_ids), -1, np.int64)
    pos = np.minimum(np.searchsorted(sorted_ids, feature_ids), sorted_ids.size - 1)
    return np.where(sorted_ids[pos] == feature_ids, labels[pos], -1)


def _subspace_residuals(W, lengths, columns, fits):
    """(len(fits), n) squared distances of W's `columns` from each affine subspace in `fits`.

    W: 2L x N (u rows, then v rows); column i is compared on the rows of its last lengths[i]
    frames only (a young track), by least squares on the basis restricted to those rows.
    fits: (mean (2L,), basis (2L, d), ...) per object.

    On the per-frame path, so vectorised over the columns: each one's normal equations
    (U^T M_i U) c = U^T M_i r_i, M_i its rows, with U^T M U for every length from cumulative
    sums over the frames. A length whose rows leave the basis short of rank is solved by
    lstsq (minimum norm) instead.
    """
    L = W.shape[0] // 2
    lengths = np.clip(np.asarray(lengths), 1, L)
    n = columns.size
    e2 = np.empty((len(fits), n))
    if n == 0:
        return e2
    age = np.arange(L)[::-1]                                          # frames back from the newest
    mask = np.tile(age[:, None] < lengths[None, :], (2, 1))          # (2L, n) rows of each column
    w = W[:, columns]
    for j, (mean, U, *_) in enumerate(fits):
        r = np.where(mask, w - mean[:, None], 0.0)
        # U^T M U for the last l frames, l = 1..L: cumulative outer products, newest frame first.
        outer = np.einsum('fi,fj->fij', U[:L], U[:L]) + np.einsum('fi,fj->fij', U[L:], U[L:])
        G_len = np.cumsum(outer[::-1], axis=0)                       # [l - 1]: last l frames
        G = G_len[lengths - 1]                                        # (n, d, d)
        b = (U.T @ r).T                                               # (n, d)
        ev = np.linalg.eigvalsh(G)
        good = ev[:, 0] > 1e-8 * np.maximum(ev[:, -1], 1e-300)
        coef = np.zeros_like(b)
        if good.any():
            coef[good] = np.linalg.solve(G[good], b[good][..., None])[..., 0]
        fit = np.einsum('nd,nd->n', b, coef)                         # |projection|^2 = b . c
        e2[j] = np.maximum(np.sum(r * r, axis=0) - fit, 0.0)
        for i in np.flatnonzero(~good):
            rows = mask[:, i]
            c, *_ = np.linalg.lstsq(U[rows], r[rows, i], rcond=None)
            e2[j, i] = np.sum((r[rows, i] - U[rows] @ c) ** 2)
    return e2


def _velocity_field(positions, velocities, at):
    """((n, 2) an object's image velocity predicted at positions `at`, spread px/frame) from its
    members' positions and velocities (m, 2): the median velocity of the _FIELD_NEIGHBOURS
    members nearest each position, and the 90th percentile of the members' own distances from
    that of their neighbours (leave one out).

    A turning body's image velocity changes across it (by 1-3 px/frame on the occlusion
    scene's near box), so one velocity for all of it lets pass a far box's tracks that barely
    move; near a position its velocity is nearly one. Members far off the object's spatial
    core (beyond _FIELD_CORE median absolute deviations: another body's tracks a fit took
    in, all on one side) are left out, so they neither vote nor widen the spread.
    """
    core = _spatial_core(positions)
    positions, velocities = positions[core], velocities[core]
    k = min(_FIELD_NEIGHBOURS, positions.shape[0] - 1)
    tree = cKDTree(positions)
    _, own = tree.query(positions, k=k + 1)
    spread = np.percentile(np.linalg.norm(velocities - np.median(velocities[own[:, 1:]], axis=1), axis=1), 90)
    predicted = np.full(at.shape, np.nan)
    finite = np.isfinite(at).all(axis=1)
    if finite.any():
        _, near = tree.query(at[finite], k=k)
        predicted[finite] = np.median(velocities[near.reshape(-1, k)], axis=1)
    return predicted, spread


def _spatial_core(positions):
    """(m,) which of an object's members' positions (m, 2) lie within _FIELD_CORE median absolute
    deviations of their median (per axis): all of them when that leaves _FIELD_NEIGHBOURS or fewer."""
    origin = np.median(positions, axis=0)
    mad = np.maximum(np.median(np.abs(positions - origin), axis=0), 1.0)
    core = (np.abs(positions - origin) <= _FIELD_CORE * mad).all(axis=1)
    return core if core.sum() > _FIELD_NEIGHBOURS else np.ones(len(positions), bool)


class OnlineSegmenter:
    """Per-frame labels and poses from a sliding window and a batch segmenter run every `run_every` frames.

    process(ids, u, v, sigma, stamp) -> FrameLabels (None until min_frames frames are held).
    """

    def __init__(self, method='sim', F=30, run_every=1, min_frames=12, min_track_frames=8,
                 coverage=0.0, segmenter_params=None, n_objects=None, min_assign_frames=3,
                 assign_threshold=4.0, noise_floor=0.5, min_overlap=3, id_memory=30,
                 spatial_neighbours=5, young_confidence=0.5, reacquire_radius=6.0,
                 reacquire_frames=6, reacquire_confidence=0.9, compute_poses=True, background=False,
                 segmenter_factory=None,
                 camera_model='weak-perspective', warm_start=True, order_gain=3.0,
                 order_persistence=5, order_min_fraction=0.03, order_silhouette_drop=0.25,
                 order_coherence=2.0, order_noise_floor=0.3, order_split_ratio=3.0, order_split_gate=3.0,
                 pose_history=90, pose_accel_std=0.0, hiding_accel_std=HIDING_ACCEL_STD, epipolar_check=None,
                 first_model_fits=2):
        if int(min_frames) < 2 or int(min_frames) > int(F):
            raise ValueError(f'min_frames must lie in [2, F={F}], got {min_frames}')
        if int(min_track_frames) < 2 or int(min_track_frames) > int(F):
            raise ValueError(f'min_track_frames must lie in [2, F={F}], got {min_track_frames}')
        if int(run_every) < 1:
            raise ValueError(f'run_every must be >= 1, got {run_every}')
        if not float(order_split_ratio) >= 0:
            raise ValueError(f'order_split_ratio must be >= 0 (0 = off), got {order_split_ratio}')
        self.method = method
        self.F = int(F)
        self.run_every = int(run_every)
        self.min_frames = int(min_frames)
        self.min_track_frames = int(min_track_frames)
        # 0: by camera model. Longer spans tell apart bodies whose motions are nearly dependent
        # over a few frames (a moving camera's background and a slow box: offline check,
        # moving-camera 8 -> 10 of 10 seeds at 0.7); under perspective they also let the affine
        # model's misfit split a near body (close-ups 8 -> 6 of 10), so 0.8 there.
        if not 0.0 <= float(coverage) <= 1.0:
            raise ValueError(f'coverage must lie in [0, 1] (0 = by camera model), got {coverage}')
        self.coverage = float(coverage) or (_PERSPECTIVE_COVERAGE if camera_model == 'perspective'
                                            else _AFFINE_COVERAGE)
        self.segmenter_params = dict(segmenter_params or {})
        self.n_objects = n_objects
        # Below this age a feature is labelled by its neighbours' vote with its motion
        # (_label_young), from it on by the subspace test alone (_label). 6 gives 2-3x fewer
        # wrong labels on feature bags (mean 0.67 -> 0.41 %, seeds 40-47) but a wholly new
        # object's tracks, voted into the objects beside it until a fit takes them in, then
        # flip between those (test_oracle_stream_labels_every_frame_with_stable_ids: 2 -> 4
        # switches), so 3 stays until the vote can answer "none of them".
        self.min_assign_frames = int(min_assign_frames)
        self.assign_threshold = float(assign_threshold)
        self.noise_floor = float(noise_floor)
        self.spatial_neighbours = int(spatial_neighbours)
        self.young_confidence = float(young_confidence)
        # A young feature within reacquire_radius px of where a track lost in the last
        # reacquire_frames frames would be takes its label as a prior of reacquire_confidence
        # (0 px: off).
        if not 0.0 < float(reacquire_confidence) < 1.0:
            raise ValueError(f'reacquire_confidence must lie in (0, 1), got {reacquire_confidence}')
        self.reacquire_confidence = float(reacquire_confidence)
        self._reacquired = LostTrackMemory(radius=max(float(reacquire_radius), 0.0),
                                           frames=max(int(reacquire_frames), 1))
        self.compute_poses = bool(compute_poses)
        if camera_model not in CAMERA_MODELS + ('perspective',):
            raise ValueError(f'camera_model must be one of {CAMERA_MODELS + ("perspective",)}, got {camera_model!r}')
        self.camera_model = camera_model
        # A perspective camera (close-ups): each body's trajectories leave its 3-D affine subspace
        # by the depth variation, to first order along one more direction, so it is segmented in
        # 4-D affine subspaces (sim's d) and posed as weak perspective, the nearest affine model.
        self._pose_camera = 'weak-perspective' if camera_model == 'perspective' else camera_model
        # Under perspective the window's labels are checked on the exact two-view geometry.
        self.epipolar_check = (camera_model == 'perspective' if epipolar_check is None
                               else bool(epipolar_check))
        # Labels start once this many successive fits agree on the number of objects (at most
        # _FIRST_MODEL_WAIT fits and _FIRST_MODEL_WAIT_FRAMES frames late; n estimated only):
        # the first window is the shortest, and a first model with one object too few hands its
        # id to the wrong body when the next fit splits it (an id switch in the first frame).
        if int(first_model_fits) < 1:
            raise ValueError(f'first_model_fits must be >= 1, got {first_model_fits}')
        self.first_model_fits = int(first_model_fits)
        # Published rotations per object id, to chain each window's gauge onto the last ones.
        # pose_accel_std > 0: each published rotation passes through a constant-angular-velocity
        # filter weighing the frame's information by direction (rotation_filter), allowing that
        # angular acceleration (rad/s^2). Off by default: it helps slow bodies seen in part
        # (offline check 62 against 60 of 80 at 1.0) but lags agile ones, and a plane's window
        # fit carries no per-axis information (README, poses).
        if not float(pose_accel_std) >= 0:
            raise ValueError(f'pose_accel_std must be >= 0 (0 = off), got {pose_accel_std}')
        if not float(hiding_accel_std) >= 0:
            raise ValueError(f'hiding_accel_std must be >= 0 (0 = off), got {hiding_accel_std}')
        # hiding_accel_std > 0 (and pose_accel_std 0): the same filter, published only for an
        # object that is hiding (_hiding): one seen in part, whose few tracks left mislead
        # its fits frame to frame, while the filter's lag stays off the agile bodies in view
        # (it takes in their measured rotations all the same, to know their motion when they
        # hide). On by default at 1.0: offline, 22 seeds, image pipeline 153 -> 157 of 176
        # (occlusion 6, 8, 20 and enter-leave 8's leaving box 8.7 -> 2.7 deg pass, none
        # fails), feature tracks 165 -> 164 (occlusion 2's far box 2.0 -> 3.2 deg fails;
        # 18's 5.3 -> 2.5).
        self._smooth_all = float(pose_accel_std) > 0
        accel = float(pose_accel_std) if self._smooth_all else float(hiding_accel_std)
        self.pose_chains = RotationChains(
            history=self.F, smoother=RotationFilter(accel_std=accel) if accel > 0 else None)
        # Per-frame poses from each object's cached shape (pose_tracking.newest_pose). The window
        # factorization of an object runs when its model is pose_refit_every frames old (one such
        # object per frame, the oldest first: objects take turns), or has lost its features or
        # stopped fitting. The affine shape of a window drifts under perspective within a few
        # frames: every 2 frames keeps the 30-frame rotation errors of a refit every frame.
        self._pose_models = {}
        self.pose_refit_every = 2
        self.pose_residual_factor = 2.0
        # background: the batch fit runs in a worker thread ('thread' or True) or process
        # ('process': no GIL shared with the per-frame work) while frames keep being labelled
        # from the last model, so per-frame latency does not carry the fit's cost.
        if background not in BACKGROUND_MODES:
            raise ValueError(f'background must be one of {BACKGROUND_MODES}, got {background!r}')
        self.background = {True: 'thread', None: 'off', False: 'off'}.get(background, background)
        if self.background == 'process' and segmenter_factory is not None:
            raise ValueError("an injected segmenter_factory cannot run in a process; use background='thread'")
        self._pool = None
        # Tests and tools may inject any estimator factory (params -> estimator with fit/labels_).
        self._factory = segmenter_factory or (lambda **p: make_segmenter(self.method, **p))
        self._injected_factory = segmenter_factory is not None
        self.warm_start = bool(warm_start)
        # Model order over time (n estimated only): see _window_order and _consistent_order.
        self.order_gain = float(order_gain)
        self.order_persistence = int(order_persistence)
        self.order_min_fraction = float(order_min_fraction)
        self.order_silhouette_drop = float(order_silhouette_drop)
        self.order_coherence = float(order_coherence)
        self.order_noise_floor = float(order_noise_floor)
        self.order_split_ratio = float(order_split_ratio)
        self.order_split_gate = float(order_split_gate)
        self._frames = 0                           # frames processed (persistence is in frames)
        self.window = SlidingWindow(self.F)
        # Poses over a longer span than the segmentation's window (_long_window): one window
        # holds too little turn to fix depth, or a plane's tilt (section 8). 0 or <= F: off.
        self.pose_history = int(pose_history)
        self._pose_window = SlidingWindow(self.pose_history) if self.pose_history > self.F else None
        self._long_general = set()     # objects whose last pose fit was rank 3 over the history
        self._plane_held = {}          # object id -> (plane fits set aside in a row, stamps held)
        self._jump_held = {}           # object id -> window fits set aside in a row (_jumps)
        self._view_counts = {}         # object id -> its features in view, the last F frames
        self._track_objects = {}       # feature id -> the object it was last labelled with
        self.associator = ObjectAssociator(min_overlap=min_overlap, memory=id_memory)
        self.segmenter_errors = 0
        self.last_error = None
        self._clear_model()

    def _clear_model(self):
        self._member_ids = np.zeros(0, np.int64)   # sorted feature ids of the last segmentation
        self._member_obj = np.zeros(0, np.int64)   # their stable object ids
        self._fit_frames = 0
        self._last_ids = np.zeros(0, np.int64)     # the last frame's features (sorted) and labels
        self._last_labels = np.zeros(0, np.int64)
        self._since_run = None
        self._pending = None                       # (future, meta) of a background fit in flight
        self._generation = getattr(self, '_generation', -1) + 1
        self._rank = None
        self._segment_seconds = 0.0
        self._order = None                         # object count kept across fits (None = none yet)
        self._order_vote = (None, 0, 0)            # (proposed count, successive fits, first frame)
        self._confirmed = 0                        # object count last reached on strong evidence
        self._left = (0, -1)                       # (object count before one left the view, frame)
        # The last model's members then (ids, objects) and the objects that stayed in view.
        self._left_members = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))
        self._vanished = {}                        # object id gone from the model -> frame it went
        self._footprint = {}                       # object id -> (lo, hi, image velocity, frame): _record_footprints
        self._last_velocity = {}                   # object id -> its image velocity when last seen (px/frame)
        self._order_since = 0                      # frame of the first model
        self._grace_span = 0                       # longest fit span since it, in its grace
        self._fit_frame = 0                        # frame whose window the last adopted fit saw
        self._fits_since_order = 0                 # fits adopted since the first model
        self._object_peak = {}                     # object id -> most features a fit gave it
        self._agreeing_fits = (0, None)            # (successive fits with one object count, it)
        self._withheld = 0                         # frames labelled but not published before that
        self._fits_withheld = 0                    # fits counted for agreement before that
        self._publishing = self.n_objects is not None or self.first_model_fits <= 1
        if hasattr(self, 'pose_chains'):
            self.pose_chains.reset()
            self._pose_models.clear()
            self._long_general.clear()
            self._view_counts.clear()
            self._track_objects.clear()
            self._plane_held.clear()
            self._jump_held.clear()

    @property
    def confirming_first_model(self):
        """Whether labels are withheld until successive fits agree on the object count (first_model_fits)."""
        return not self._publishing and self.window.fill >= self.min_frames

    @property
    def model_order(self):
        """Number of objects kept across fits (None before the first fit, or when n_objects is given)."""
        return self._order

    @property
    def dropped(self):
        """Input dropped so far, per kind (the window's counters)."""
        return dict(self.window.dropped)

    def reset(self):
        """Forget the window and the model (object ids handed out stay retired)."""
        self.window.reset()
        if self._pose_window is not None:
            self._pose_window.reset()
        self.associator.reset()
        self._clear_model()
        self._reacquired.reset()

    # -- per frame ---------------------------------------------------------
    def process(self, ids, u, v, sigma=None, stamp=0, behind=False):
        """Add one frame; FrameLabels once the window holds min_frames frames and the first model
        is confirmed (first_model_fits), else None.

        behind: the caller has more frames waiting (it fell behind the camera). The frame is
        then posed without a refit (_light_pose), which costs a few ms where a refit costs
        10-45, so the caller catches up instead of dropping frames; the refit due waits for
        the next frame that is not behind."""
        t0 = time.perf_counter()
        self._frames += 1
        resets = self.window.dropped['reset']
        check = self.window.push(ids, u, v, sigma, stamp)
        if self.window.dropped['reset'] != resets:
            # Time went backwards (a looped bag): the old model describes another scene.
            self.associator.reset()
            self._clear_model()
            self._reacquired.reset()
            if self._pose_window is not None:
                self._pose_window.reset()
        if not check.accepted:
            return None
        self._reacquired.observe(check.ids, check.u, check.v)
        if self._pose_window is not None and self.compute_poses:
            # Frames the segmentation window has accepted and checked for a tracker restart.
            self._pose_window.push(check.ids, check.u, check.v, check.sigma, check.stamp, check_restart=False)
        first = self.background != 'off' and not self._member_ids.size
        if self.window.fill < self.min_frames:
            if first and self._pending is None and self.window.fill >= self.min_track_frames:
                # Start the first fit in the background a frame or two before labels are due,
                # so no frame pays for a whole fit in line (it would set the latency's p99).
                self._segment(self.window.X, self.window.ids, self.window.run_lengths(), early=True)
            return None
        X = self.window.X
        win_ids = self.window.ids
        run = self.window.run_lengths()
        # Without any model yet, wait for the early first fit rather than label nothing.
        ran = self._collect(wait=first)
        if self._since_run is None or self._since_run + 1 >= self.run_every:
            ran = self._segment(X, win_ids, run) or ran
        else:
            self._since_run += 1
        cols = np.searchsorted(win_ids, check.ids)
        labels, bases, W = self._label(X, run, cols, check.ids)
        labels = self._label_young(labels, run[cols], check, W, cols, bases, X)
        order = np.argsort(check.ids, kind='stable')
        self._last_ids, self._last_labels = check.ids[order], labels[order]
        self._reacquired.record(check.ids, check.u, check.v, labels)
        self._remember_track_objects(check.ids, labels)
        object_ids = np.unique(labels[labels >= 0])
        rotations, translations = self._poses(X, run, cols, labels, object_ids, bases, check, light=behind)
        stats = {
            'rank': -1 if self._rank is None else int(self._rank),
            'n_objects': int(object_ids.size),
            'window_fill': self.window.fill,
            'window_features': int(win_ids.size),
            'segmented_features': int(self._member_ids.size),
            'fit_frames': int(self._fit_frames),
            'ran_segmenter': ran,
            'segment_seconds': self._segment_seconds,
            'frame_seconds': time.perf_counter() - t0,
            'light_poses': bool(behind),
        }
        if not self._publishing:
            # (Labelled and posed all the same: only the output waits for the first model.)
            self._withheld += 1
            if (self._agreeing_fits[0] < self.first_model_fits and self._fits_withheld <= _FIRST_MODEL_WAIT
                    and self._withheld <= _FIRST_MODEL_WAIT_FRAMES):
                return None
            self._publishing = True
        return FrameLabels(check.stamp, check.ids, check.u, check.v, labels, object_ids,
                           rotations, translations, stats)

    def _segment(self, X, win_ids, run, early=False):
        """Start (background) or run the batch segmenter on the tracks complete over the last T frames.

        T is the longest span, at least min_track_frames, whose complete tracks cover
        `coverage` of the features in view and half of each object's (by the last frame's
        labels), so a newly entered object soon takes part and none drops out of the fit.
        Returns True when a new model was adopted now.
        """
        if self._pending is not None:
            return False                      # one fit at a time; the frame is labelled from the model
        n_cur = int(np.count_nonzero(run > 0))
        spans = np.arange(self.window.fill, self.min_track_frames - 1, -1)
        covered = run.size - np.searchsorted(np.sort(run), spans, side='left')
        ok = covered >= self.coverage * n_cur
        if self._last_ids.size:
            # Nor most of one object's features (_OBJECT_COVERAGE), by the last frame's labels.
            last = np.where(run > 0, _labels_of(self._last_ids, self._last_labels, win_ids), -1)
            # Nor most of the tracks one holds far off its spatial core and has held for
            # _OFF_CORE_FRAMES: another body's, given it by a fit that saw too few of them to
            # split them off (enter-leave images 213: the entering box's first 7 tracks went to
            # the leaving box at the other border, and the span, kept long for the leaving
            # box's tracks, left out the entering box's new ones for 30 frames).
            groups = []
            for obj in np.unique(last[last >= 0]):
                mine = np.flatnonzero(last == obj)
                off = mine[~_spatial_core(X[-1, mine])]
                groups += [run[mine], run[off[run[off] >= max(self.min_track_frames, _OFF_CORE_FRAMES)]]]
            # Nor most of the tracks no object explains (old enough to have been tested, and
            # failed): an object coming out from behind another, or entering, is made of them.
            groups.append(run[(last < 0) & (run >= self.min_track_frames)])
            for r in groups:
                if r.size >= 2 * _MIN_MEMBERS:
                    r = np.sort(r)
                    ok &= r.size - np.searchsorted(r, spans, side='left') >= _OBJECT_COVERAGE * r.size
        good = np.flatnonzero(ok)
        T = int(spans[good[0]]) if good.size else self.min_track_frames
        held = self._held(win_ids, run)
        sel = (run >= T) & ~held
        if np.count_nonzero(sel) < 2 * _MIN_MEMBERS:
            return False
        self._since_run = 0
        job = (X[-T:, sel].copy(), _nan_sigma(self.window.sigma[sel]), self._warm_start(win_ids[sel]),
               self._epipolar_job(X[:, sel], self.window.sigma[sel]))
        meta = (win_ids[sel], T, self._generation, win_ids[held], self._member_labels(win_ids[held]), self._frames,
                early)
        if self.background != 'off' and (self._member_ids.size or early):
            # (Else the first fit runs in line: until it there is no model to label frames with.)
            self._pending = (self._executor().submit(*self._job(*job)), meta)
            return False
        return self._adopt(_fit(self._factory, self._params(), *job), meta)

    def _params(self):
        params = dict(self.segmenter_params)
        params.setdefault('n_objects', self.n_objects)
        if self.method == 'sim' and not self._injected_factory and self.camera_model == 'perspective':
            params.setdefault('d', 4)
        return params

    def _job(self, Xs, sigma, warm=None, tracks=None):
        """Callable and arguments of one fit for the executor (picklable in process mode)."""
        if self.background == 'process':
            return _fit_by_name, self.method, self._params(), Xs, sigma, warm, tracks
        return _fit, self._factory, self._params(), Xs, sigma, warm, tracks

    def _warm_start(self, feature_ids):
        """fit() arguments from the last model (previous labels and rank), or None.

        The window moved by a frame or a few since: the last labelling is a strong candidate
        and its rank per object narrows sim's rank scan (about 2.5x fewer candidates).
        """
        if (self.method != 'sim' or self._injected_factory or self._rank is None
                or self._member_ids.size == 0 or not self.warm_start):
            return None
        return {'init_labels': self._member_labels(feature_ids), 'init_rank': int(self._rank)}

    def _executor(self):
        if self._pool is None:
            if self.background == 'process':
                self._pool = FitProcess.take_prestarted() or FitProcess()
            else:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='ms_ros_segmenter')
        return self._pool

    def warm_up(self, timeout=0.0):
        """Start the background process now and prime it (its imports take a second or more).

        Waits up to `timeout` seconds for it to be ready; returns True when it is. A node
        waits before subscribing, so the first frames are not queued behind the imports.
        """
        if self.background != 'process':
            return True
        future = self._executor().submit(_prime_method, self.method)
        if timeout:
            try:
                future.result(timeout=timeout)
            except Exception:      # TimeoutError, or the process died: the first fit will say
                return False
        return future.done()

    def _adopt(self, outcome, meta):
        """Make a finished fit the current model (stable ids through the associator); True if adopted."""
        ids_sel, T, generation, held_ids, held_obj, frame, early = meta
        # The frame whose window the fit saw: a background fit lands a frame or more after it,
        # and the first model's grace (order_persistence frames in which the order follows the
        # window) is counted in the frames fitted, not in the frames it took to fit them.
        self._fit_frame = frame
        # (Each fit that lands counts towards the first model's wait, failed or not.)
        self._fits_withheld += not (early or self._publishing)
        if generation != self._generation:
            return False                      # fitted on a window that has been reset since
        if isinstance(outcome, Exception):
            # A degenerate window must not stop the stream: keep the previous model.
            self.segmenter_errors += 1
            self.last_error = f'{type(outcome).__name__}: {outcome}'
            return False
        labels, self._rank, self._segment_seconds, orders, rigid, checked, apart, moving, robust = outcome
        if orders and self.n_objects is None:
            n_fit = int(np.unique(labels[labels >= 0]).size)
            labels = self._consistent_order(labels, orders, ids_sel, T, rigid, apart, moving, robust)
            if checked is not None and self._order != n_fit and self._order not in checked:
                # The order jumped past the candidates the worker checked (rare): check here.
                X = self.window.trajectories(ids_sel)
                sigma = self.window.sigma[np.searchsorted(self.window.ids, ids_sel)]
                labels = epipolar.WindowGeometry(*self._epipolar_tracks(X, sigma)).reassign(labels)
        before = set(self._member_obj.tolist())
        fresh_from = self.associator.next_id
        # (With the ids published last frame: tracks born since the last fit were shown under them.)
        fitted_obj = self.associator.update(ids_sel, labels,
                                            _labels_of(self._last_ids, self._last_labels, ids_sel))
        fitted_obj = self._rejoin_hidden(ids_sel, fitted_obj, before, held_ids, held_obj, T, fresh_from)
        order = np.argsort(np.concatenate([ids_sel, held_ids]), kind='stable')
        self._member_ids = np.concatenate([ids_sel, held_ids])[order]
        self._member_obj = np.concatenate([fitted_obj, held_obj])[order]
        if fitted_obj.size:
            sizes = np.bincount(fitted_obj[fitted_obj >= 0]) if (fitted_obj >= 0).any() else []
            for obj, n in enumerate(sizes):
                if n:
                    self._object_peak[obj] = max(self._object_peak.get(obj, 0), int(n))
            self._record_footprints(ids_sel, fitted_obj, sizes)
            for obj, n in enumerate(sizes):
                velocity = self._image_velocity(ids_sel[fitted_obj == obj]) if n else None
                if velocity is not None:
                    self._last_velocity[obj] = velocity
        # Only objects of the model are remembered (ids are never reused: the dict stays small).
        current = set(self._member_obj.tolist())
        self._object_peak = {o: n for o, n in self._object_peak.items() if o in current}
        # Objects gone from the model are remembered for F frames: one may come back (_rejoin_hidden).
        self._vanished.update({int(o): self._frames for o in before - current if o >= 0})
        self._footprint = {o: fp for o, fp in self._footprint.items() if o in current or o in self._vanished}
        self._last_velocity = {o: v for o, v in self._last_velocity.items() if o in current or o in self._vanished}
        self._fit_frames = T
        k = int(np.unique(fitted_obj[fitted_obj >= 0]).size)
        if not early or self._publishing:
            # (The early first fit, of a window shorter than min_frames, started so that labels
            # are due without a fit in line, does not vouch for the first model's count.)
            n, last = self._agreeing_fits
            self._agreeing_fits = (n + 1 if k == last else 1, k)
        return True

    def _epipolar_tracks(self, X, sigma):
        """(whole-window trajectories X (n, N, 2), pixel sigma (N,)) for the epipolar check; X
        must be the caller's own array (a column selection of the window): the worker keeps it."""
        # (Floored at the noise floor: a tracker's sigma below half a pixel is optimistic.)
        sigma = np.maximum(np.where(np.isfinite(sigma), sigma, self.noise_floor), self.noise_floor)
        return X, sigma

    def _epipolar_job(self, X, sigma):
        """The fit job's epipolar input (_fit's tracks), None when the check is off."""
        if not self.epipolar_check:
            return None
        near = None if self._order is None else {self._order - 1, self._order, self._order + 1}
        return self._epipolar_tracks(X, sigma), near

    def _rejoin_hidden(self, ids_sel, fitted_obj, before, held_ids, held_obj, T, fresh_from=None):
        """Object ids of a fit, where a new object is a hidden one coming back: it takes its id.

        A new object is one not in the model before the fit (`before`) whose id the associator
        handed out in this fit (fresh_from: its next_id before the fit; None: any id not in
        before). One that got back an id of its own from the associator's memory is not new:
        enter-leave features 184 at fit lag 1, the entering box merged with the staying one for a
        fit, split off again under its own id, and was taken for the leaving box held on its
        last 4 tracks, whose id it kept to the end. (That merge itself _held now avoids.)

        An object hidden down to a few tracks keeps its id on them (_held); its tracks born
        when it comes back form a new object in the fit. The new object is the hidden one
        (held, or gone from the model in the last F frames) when it is where that one was last
        seen whole (_near_footprint) and the two move as one body and the new one as no other
        object of the fit (_shares_motion), or when the held tracks lie in the new object's
        affine subspace over the fit's frames (within assign_threshold times its own noise, as
        a feature joins an object in _label). Where the two never were in view together (the
        hidden one went wholly out of sight before the new tracks were born), or too briefly
        for the subspaces to tell the new object from the others (within _REJOIN_MARGIN), an
        image velocity clearly the hidden one's last and no other object's is the motion
        evidence (_velocity_clear, _one_body_or_apart).
        """
        current = set(int(o) for o in fitted_obj[fitted_obj >= 0])
        self._vanished = {o: f for o, f in self._vanished.items()
                          if self._frames - f <= self.F and o not in current}
        # (Also one gone from the model in this very fit: its tracks left the fit's span.)
        gone_now = set(int(o) for o in before if o >= 0) - current
        hidden = sorted(set(int(h) for h in held_obj[held_obj >= 0]) | set(self._vanished) | gone_now)
        new_objs = [o for o in sorted(current) if o not in before and (fresh_from is None or o >= fresh_from)]
        if not hidden or not new_objs:
            return fitted_obj
        fitted_obj = fitted_obj.copy()
        win_ids = self.window.ids
        remembered = self.associator.lookup(win_ids)
        for new in new_objs:
            group = ids_sel[fitted_obj == new]
            if group.size < _MIN_MEMBERS:
                continue
            others = [ids_sel[fitted_obj == o] for o in sorted(current) if o != new]
            for old in hidden:
                held = held_ids[held_obj == old]
                tracks = np.union1d(win_ids[remembered == old], held)
                tracks = np.setdiff1d(tracks, group)
                near = self._near_footprint(group, old)
                if ((near and (self._shares_motion(group, tracks, others)
                               or (self._velocity_clear(group, old, others)
                                   and self._one_body_or_apart(group, tracks))
                               or (len(hidden) == 1 and self._moves_unlike(group, others)
                                   and self._one_body_or_apart(group, tracks))))
                        or (held.size and self._fits_subspace(group, held, T))):
                    fitted_obj[fitted_obj == new] = old
                    self.associator.rename(new, old)
                    self._vanished.pop(old, None)
                    hidden.remove(old)
                    break
        return fitted_obj

    def _image_velocity(self, ids, frames=3):
        """Median image step (px/frame, (2,)) of the tracks ids over the window's last `frames`
        steps, None with fewer than _MIN_MEMBERS steps."""
        X = self.window.trajectories(ids)[-frames - 1:]
        steps = np.diff(X, axis=0).reshape(-1, 2)
        steps = steps[np.isfinite(steps).all(axis=1)]
        return np.median(steps, axis=0) if steps.shape[0] >= _MIN_MEMBERS else None

    def _moves_unlike(self, group, others):
        """Whether most tracks of a new object (ids `group`) move unlike every other object
        of the fit (the track sets `others`) by _moves_as's velocity gate.

        The one object hidden where a new object appears, which moves as none of the others,
        is that object back, whatever its velocity when last seen: the far box of occlusion
        features seed 75 turned its slow drift round (wobble) in the 13 frames it was hidden,
        and came back as a new object (an id switch) by _velocity_clear."""
        others = [o for o in others if o.size >= _MIN_MEMBERS]
        if not others:
            return False
        win = self.window.ids
        cols = np.searchsorted(win, group)
        moves = self._moves_as(self.window.X, cols, [np.searchsorted(win, o) for o in others])
        return bool(np.mean(~moves.any(axis=0)) > 0.5)

    def _velocity_clear(self, group, old, others):
        """Whether a new object (its tracks `group`) moves in the image clearly as the hidden
        object `old` did when last seen and as no other object (the tracks `others`) does now:
        every other's velocity _REJOIN_VELOCITY_MARGIN times farther from its own than old's,
        plus _REJOIN_VELOCITY_SLACK px/frame. False without the velocities (too few steps)."""
        v_old = self._last_velocity.get(old)
        v_new = self._image_velocity(group)
        if v_old is None or v_new is None:
            return False
        d_others = [float(np.linalg.norm(v_new - v)) for v in map(self._image_velocity, others)
                    if v is not None]
        if not d_others:
            return False
        d_old = float(np.linalg.norm(v_new - v_old))
        return min(d_others) >= _REJOIN_VELOCITY_MARGIN * d_old + _REJOIN_VELOCITY_SLACK

    def _record_footprints(self, ids_sel, fitted_obj, sizes):
        """Remember, for each object of a fit with most of its tracks (_FOOTPRINT_SHARE of its
        peak) in view, the box its tracks fill in the newest frame and their image velocity."""
        X = self.window.trajectories(ids_sel)[-2:]
        for obj, n in enumerate(sizes):
            if n < max(_MIN_MEMBERS, _FOOTPRINT_SHARE * self._object_peak.get(obj, 0)):
                continue
            prev, now = X[:, fitted_obj == obj]
            seen = np.isfinite(now[:, 0])
            if np.count_nonzero(seen) < _MIN_MEMBERS:
                continue
            step = (now - prev)[seen & np.isfinite(prev[:, 0])]
            velocity = np.median(step, axis=0) if step.shape[0] else np.zeros(2)
            self._footprint[obj] = (now[seen].min(axis=0), now[seen].max(axis=0), velocity, self._frames)

    def _near_footprint(self, a_ids, obj):
        """Whether the tracks a_ids are now where object obj was last seen whole: within the box
        its tracks filled then (_record_footprints), widened by half its size and moved on by its
        image velocity since. (Two objects translating alike, one leaving the view and one
        entering it far away, share a motion over a window; not a place.)"""
        now = self.window.trajectories(a_ids)[-1]
        now = now[np.isfinite(now[:, 0])]
        if now.shape[0] == 0:
            return False
        return bool(self._in_footprint(np.median(now, axis=0)[None], obj)[0])

    def _in_footprint(self, points, obj):
        """(n,) whether each image point (n, 2) lies where object obj was last seen whole
        (_near_footprint's box); all False without a footprint."""
        if obj not in self._footprint:
            return np.zeros(len(points), bool)
        lo, hi, velocity, frame = self._footprint[obj]
        # (Extrapolated at most the box's larger side: image velocities of a frame do not last.)
        reach = float(np.max(hi - lo))
        shift = np.clip(velocity * (self._frames - frame), -reach, reach)
        margin = 0.5 * (hi - lo)
        return (np.all(points >= lo - margin + np.minimum(shift, 0), axis=1)
                & np.all(points <= hi + margin + np.maximum(shift, 0), axis=1))

    def _shares_motion(self, a_ids, b_ids, others=()):
        """Whether the tracks a_ids and b_ids move as one rigid body, and a_ids as no other:
        over the longest span of the window (at least _REJOIN_SPAN frames) where each set has
        _MIN_MEMBERS complete tracks, both lie in the 3-D affine subspace of both together
        (Costeira-Kanade eq. 3: one rigid body's trajectories span at most four dimensions;
        _joint_misfit within _REJOIN_MISFIT), and _REJOIN_MARGIN times better than a_ids
        with any of the track sets `others` over that span (over a few frames smooth motions
        look alike: a near tie is no evidence)."""
        span = self._common_span(a_ids, b_ids, most_of_a=True)
        if span is None:
            return False
        misfit = self._joint_misfit(a_ids, b_ids, span)
        if not misfit <= _REJOIN_MISFIT:
            return False
        return all(_REJOIN_MARGIN * misfit <= self._joint_misfit(a_ids, c_ids, span) for c_ids in others)

    def _one_body_or_apart(self, a_ids, b_ids):
        """Whether the tracks a_ids and b_ids lie in one 3-D affine subspace where both are in
        view (_joint_misfit within _REJOIN_MISFIT over _common_span), or never were in view
        together long enough to tell."""
        span = self._common_span(a_ids, b_ids, most_of_a=True)
        return span is None or self._joint_misfit(a_ids, b_ids, span) <= _REJOIN_MISFIT

    def _common_span(self, a_ids, b_ids, window=None, most_of_a=False):
        """(first row, length) of the longest (then newest) span of the window (or of `window`, a
        SlidingWindow) where a_ids and b_ids each have _MIN_MEMBERS complete tracks; None if
        shorter than _REJOIN_SPAN. most_of_a: the span where most of a_ids are complete (then
        the longest, then the newest): a new object's oldest tracks may be a few of another
        body's, taken into the new one's fit, and the longest span then sees only those."""
        if a_ids.size < _MIN_MEMBERS or b_ids.size < _MIN_MEMBERS:
            return None
        window = window or self.window
        seen = np.isfinite(window.trajectories(np.concatenate([a_ids, b_ids]))).all(axis=2)
        n, na = seen.shape[0], a_ids.size
        missing = np.vstack([np.zeros((1, seen.shape[1]), np.int64), np.cumsum(~seen, axis=0)])
        best, best_key = None, None
        for length in range(n, _REJOIN_SPAN - 1, -1):
            # Row s: which tracks are complete over rows s .. s + length - 1 (every start at once).
            full = missing[length:] == missing[:-length]
            n_a = full[:, :na].sum(axis=1)
            ok = (n_a >= _MIN_MEMBERS) & (full[:, na:].sum(axis=1) >= _MIN_MEMBERS)
            if not ok.any():
                continue
            if not most_of_a:
                return int(np.flatnonzero(ok)[-1]), length
            start = int(np.flatnonzero(ok & (n_a == n_a[ok].max()))[-1])
            if best_key is None or n_a[start] > best_key:
                best, best_key = (start, length), int(n_a[start])
        return best

    def _joint_misfit(self, a_ids, b_ids, span, window=None):
        """How far the complete tracks of a_ids and of b_ids over span (of the window, or of
        `window`) lie from one 3-D affine subspace: the larger median track distance of the two
        sets, in units of the noise either set leaves alone (inf when one has fewer than
        _MIN_MEMBERS complete tracks)."""
        s, length = span
        X = (window or self.window).trajectories(np.concatenate([a_ids, b_ids]))[s:s + length]
        full = np.isfinite(X).all(axis=(0, 2))
        na = a_ids.size
        if full[:na].sum() < _MIN_MEMBERS or full[na:].sum() < _MIN_MEMBERS:
            return np.inf
        W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
        Wa, Wb = W[:, :na][:, full[:na]], W[:, na:][:, full[na:]]
        # Jointly: each set alone may show one face of the body (a plane, 2-D).
        noise = max(_affine_basis(Wa, 3, self.noise_floor)[2], _affine_basis(Wb, 3, self.noise_floor)[2])
        misfits, _ = self._subspace_misfits(np.concatenate([Wa, Wb], axis=1), Wa, Wb)
        return max(misfits) / noise

    def _subspace_misfits(self, Wg, *Wos):
        """([median rms distance (px) of the trajectories of each Wo from the 3-D affine subspace
        of Wg], the noise Wg's own tracks leave); all 2L x n."""
        mean, U, noise = _affine_basis(Wg, 3, self.noise_floor)
        out = []
        for Wo in Wos:
            r = (Wo - mean[:, None]) - U @ (U.T @ (Wo - mean[:, None]))
            out.append(float(np.median(np.sqrt(np.sum(r ** 2, axis=0) / Wg.shape[0]))))
        return out, noise

    def _in_subspace(self, Wg, Wo):
        """Whether the median trajectory of Wo lies in the 3-D affine subspace of Wg (both 2L x n)
        within assign_threshold times the noise Wg's own tracks leave."""
        (misfit,), noise = self._subspace_misfits(Wg, Wo)
        return misfit <= self.assign_threshold * noise

    def _fits_subspace(self, group_ids, other_ids, T):
        """Whether the tracks other_ids lie in the affine subspace of group_ids over the last T frames."""
        X = self.window.trajectories(np.concatenate([group_ids, other_ids]))[-T:]
        seen = np.isfinite(X).all(axis=(0, 2))
        n = group_ids.size
        if seen[:n].sum() < _MIN_MEMBERS or not seen[n:].any():
            return False
        W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
        return self._in_subspace(W[:, :n][:, seen[:n]], W[:, n:][:, seen[n:]])

    def _held(self, win_ids, run):
        """Window columns whose label is held rather than refitted: the last tracked features of an
        object that was a full object once and now has fewer than _MIN_MEMBERS in view (leaving
        the image, or hidden), or fewer than an object of the model order (_min_group) and no
        new tracks where it was last seen whole (leaving). So few tracks cannot be told apart
        by their subspace, and fitted with the rest they are lumped with a neighbour or dragged
        a few of its features into a spurious group; their tracks are unbroken since they were
        labelled, so they keep it.
        """
        held = np.zeros(win_ids.size, bool)
        if not self._object_peak or not self._member_ids.size:
            return held
        in_view = run > 0
        prev = self._member_labels(win_ids[in_view])
        if not (prev >= 0).any():
            return held
        counts = np.bincount(prev[prev >= 0])
        # Also one with fewer tracks than an object of the model order (_min_group) and no new
        # tracks where it was last seen whole: fitted with the rest, a leaving box's last 7
        # tracks made a group with 65 of the box beside it, which took a new id (enter-leave
        # feature tracks, seed 69). One coming back from behind another is fitted with its
        # new tracks there, which then keep its id.
        few = self._min_group(int(in_view.sum()))
        # (few is at least 2 _MIN_MEMBERS: the objects below it include those below _MIN_MEMBERS.)
        once_whole = [o for o, n in enumerate(counts)
                      if 0 < n < few and self._object_peak.get(o, 0) >= 2 * _MIN_MEMBERS]
        if not once_whole:
            return held
        view_cols = np.flatnonzero(in_view)
        new_cols = view_cols[prev < 0]
        new_uv = self.window.X[-1][new_cols]
        # (Of an object that lost most of its tracks, a new track already published as another
        # object's is that object's: enter-leave features 184, the entering box's new tracks
        # where the leaving box was last seen whole kept the leaving box's last 7 tracks in the
        # fit, and its cut for two objects put them apart and the entering and the staying box
        # together: two switches. Not so of one near its most tracks, a young one, whose new
        # tracks the frames' labelling may have given to a neighbour: enter-leave images 2.)
        shown = _labels_of(self._last_ids, self._last_labels, win_ids[new_cols])

        def new_tracks_of(o):
            mine = self._in_footprint(new_uv, o)
            if counts[o] < 0.5 * self._object_peak[o]:
                mine &= np.isin(shown, (-1, o))
            return np.count_nonzero(mine)

        vanishing = [o for o in once_whole if counts[o] < _MIN_MEMBERS or new_tracks_of(o) < _MIN_MEMBERS]
        held[view_cols[np.isin(prev, vanishing)]] = True
        return held

    def _window_order(self, orders, N, T, allow_one=False, rigid=None, apart=None, moving=None, robust=None):
        """(object count this window supports, whether the evidence is strong).

        Going from k to k+1 objects must lower the total squared distance to the subspaces by
        more than `order_gain` times what one more affine subspace (4 x 2T parameters) fitted
        to noise alone would, the noise taken from the best fit, and leave no group smaller
        than an object (mean + 3 directions) or, unless it gains four times that, a much
        worse silhouette. The tau rule of the batch segmenter compares mean residuals only,
        which noise dominates in short windows. A split into two halves far apart in the image
        (apart: _split_apartness, at least _APART_GAP) needs _APART_BAR of that gain; one into
        two halves that move apart (moving: _split_speeds, at least _SPEED_SEP) _SPEED_BAR.
        No gain is more than it is without the few tracks that bent a subspace (robust:
        _robust_drops).
        """
        # The noise of the best fit, but not below order_noise_floor pixels: splitting a body
        # lowers the affine model's own error too, which dominates with sub-pixel tracks.
        orders.pop('noise', None)
        floor = max(min(o[1] for o in orders.values()), 2 * T * self.order_noise_floor ** 2)
        min_group = self._min_group(N)
        gains = {}                             # k -> gain of k + 1 objects over k (0: not valid)
        raw = {}                               # the same without the size and silhouette checks
        checked = {}                           # raw, 0 where the split looks like model mismatch
        settled = self._order is not None and not self._first_model_grace()
        # The first model has no history to confirm it: it asks for more evidence.
        bar = self.order_gain * (1.5 if self._order is None else 1.0)
        far_apart = {k for k, gap in (apart or {}).items() if gap >= _APART_GAP}
        moving_apart = {k for k, sep in (moving or {}).items() if sep >= _SPEED_SEP}
        unit = 4.0 * max(floor, 1e-12)         # a gain's unit: one more subspace fitted to noise
        for k in sorted(orders):
            if k + 1 not in orders:
                continue
            labels, rss, sil, groups = orders[k + 1][:4]
            sizes = np.bincount(labels[labels >= 0], minlength=k + 1)
            # (From the mended distance for k when there is one: _mended_residual.)
            base = orders[k][5 if len(orders[k]) > 5 else 1]
            raw[k] = gain = N * (base - rss) / unit
            if rss > base and self._order is not None and k >= self._order:
                # An object more fitting worse than the model's count is a poor cut, not
                # evidence against a new object: both sides judged on the refined labels they
                # carry (_refined_distance), for adding it only. Not for objects the model has
                # (a refined split of one body fits its noise, and the poor cut is what lets an
                # over-split go), nor as the batch fit's own count (raw: _fit_count_counts).
                gain = N * (min(base, _refined_distance(orders[k], k))
                            - min(rss, _refined_distance(orders[k + 1], k + 1))) / unit
            if k in (robust or {}) and k not in far_apart:
                # What a track or two of another motion gain is no object's (and less than one
                # more subspace fitted to noise gains is none). Not for a split into halves far
                # apart, which tracks riding on a subspace do not make: an entering box's few
                # tracks along the border carry its strip's directions on a few of them
                # (enter-leave images 2: its split from the leaving box, 2.1 -> 1.3).
                cap = robust[k] / unit if robust[k] >= unit else 0.0
                raw[k], gain = min(raw[k], cap), min(gain, cap)
            # Three groups have a lower silhouette than two as a rule: the silhouette guards
            # moderate gains only, not a strong one (four times the bar).
            sil_ok = sil >= orders[k][2] - self.order_silhouette_drop or gain >= 4.0 * bar
            valid = sizes.min() >= min_group and sil_ok
            if groups is not None:
                # A rigid object fits its own subspace at the noise level; a group of broken
                # tracks (occlusion edges, drifting corners) does not, however much it gains.
                valid = valid and groups.max() <= self.order_coherence * floor
            checked[k] = raw[k]
            if (rigid or {}).get(k):
                # The exact two-view geometry says one rigid body: no object, however early.
                raw[k] = checked[k] = min(raw[k], 0.0)
                valid = False
            elif k not in far_apart and self._mismatch_split(orders[k], orders[k + 1], gain * unit, floor):
                # Model mismatch rather than an object: it neither adds nor keeps one once the
                # order has settled (during the first frames of a model the window decides).
                # (It splits a body into neighbouring parts, never into two far apart.)
                checked[k] = min(raw[k], 0.0)
                valid = valid and not settled
            gains[k] = gain if valid else 0.0
        k, strong = min([o for o in orders if o >= 2] or [1]), False
        def split_bar(k):
            return bar * (_SPEED_BAR if k in moving_apart else _APART_BAR if k in far_apart else 1.0)

        while gains.get(k, 0.0) >= split_bar(k):
            strong = gains[k] >= 4.0 * self.order_gain
            k += 1
        if allow_one and k == 2 and 1 in raw and raw[1] < split_bar(1):
            # No split of the window gains what two bodies would: one object (its count judged
            # on the plain gain: the checks above are for adding an object, not for keeping one).
            # Only once all but one object left the view, or one is all there was: two bodies
            # moving alike for a few frames are not merged.
            k = 1
        if strong:
            # Objects added on strong evidence are kept on the plain residual gain (below).
            self._confirmed = max(self._confirmed, k)
        return k, strong, gains, raw, checked

    def _mismatch_split(self, coarse, fine, drop, floor):
        """Whether going from the coarse to the fine labelling splits a body only as model mismatch does.

        Under strong perspective the affine model leaves structure in every rigid body, so any
        of them gains from a split. The fine labelling splits one coarse group (the parent);
        the split must lower the parent's distance per member `order_split_ratio` times more
        than splitting any other group would lower its own (that group's split gain counts
        only when it passes order_split_gate, in the gain units of _window_order: noise alone
        gives about 2). drop: total squared distance the fine labelling gains.
        """
        splits = fine[4] if len(fine) > 4 else None
        if splits is None or self.order_split_ratio <= 0:
            return False
        k = splits.size
        a, b = coarse[0], fine[0]
        parent, parent_of = _split_parent(a, b, k)
        if parent is None:
            return False
        n_parent = max(int(np.count_nonzero(a == parent)), 1)
        sizes = np.maximum(np.bincount(b[b >= 0], minlength=k), 1)
        others = (parent_of != parent) & (splits >= self.order_split_gate * 4.0 * floor)
        if not others.any():
            return False
        return drop / n_parent < self.order_split_ratio * np.max(splits[others] / sizes[others])

    def _min_group(self, N):
        """Fewest features a group needs to count as an object in the model-order decision."""
        return max(2 * _MIN_MEMBERS, int(np.ceil(self.order_min_fraction * N)))

    def _fit_count_counts(self, n_fit, k_w, raw, allow_one):
        """Whether the batch segmenter's own object count n_fit, above the window order k_w
        (raw: residual gain of each added object), stands as evidence.

        Its choice (subspace silhouette and residual ratio) is evidence too: an entering object
        with few tracks gains little residual yet. Not against one object whose split gains
        nothing (k_w 1: one body whose motion is degenerate over the window, which its shape
        interaction matrix shows as blocks), nor when its last object gains no residual at all:
        warm-started from an over-split, the batch fit kept two boxes split in two for 13
        frames (enter-leave images, seed 17: 4.9 % wrong and 2 switches, now 1.0 % and none).
        """
        if not raw.get(n_fit - 1, np.inf) > 0.0:
            return False
        return k_w > 1 or not allow_one or raw.get(1, np.inf) >= self.order_gain

    def _merge_unproven(self, feature_ids, labels):
        """Whether the fewer objects of `labels` (of feature_ids) join two objects of the last
        model that their common history does not show to be one body: over the longest span of
        the pose history where each has _MIN_MEMBERS complete tracks, shorter than the window
        (F frames) or with a joint misfit beyond _REJOIN_MISFIT (_joint_misfit).

        A lower order's fit that explains a short window as well as the kept one is absence of
        evidence, not evidence of one body: an entering and a leaving box that translate alike
        in the image share one 3-D affine subspace within 0.1-0.2 noise over their first 17
        common frames (enter-leave images, seed 2), and merging them put 14-22 % of the features
        on the wrong object for 13 frames.
        """
        prev = self._member_labels(feature_ids)
        history = self._pose_window or self.window
        for group in np.unique(labels[labels >= 0]):
            inside = labels == group
            objs = [o for o in np.unique(prev[inside & (prev >= 0)])
                    if np.count_nonzero(inside & (prev == o)) >= _MIN_MEMBERS]
            for i, a in enumerate(objs):
                for b in objs[i + 1:]:
                    a_ids, b_ids = feature_ids[prev == a], feature_ids[prev == b]
                    span = self._common_span(a_ids, b_ids, history)
                    if span is None or span[1] < self.F or not (
                            self._joint_misfit(a_ids, b_ids, span, history) <= _REJOIN_MISFIT):
                        return True
        return False

    def _returning(self, feature_ids, labels):
        """Whether a group of `labels` (of feature_ids) is an object that left the view coming
        back: most of its tracks (and at least _MIN_MEMBERS) were no members of an object that
        stayed in view when it left (self._left_members): tracked anew, or its own tracks found
        again. A split of a body still in view is made of that body's tracks. (After the leaving
        box left, the staying one split in two on gains at the bar, 3.0-3.2, and the split was
        taken at once for the leaving box back: enter-leave images seeds 11, 20.)"""
        ids, objs, stayed = self._left_members
        prev = _labels_of(ids, objs, feature_ids)
        foreign = ~np.isin(prev, stayed)
        for group in np.unique(labels[labels >= 0]):
            inside = labels == group
            n_new = int(np.count_nonzero(foreign & inside))
            if n_new >= _MIN_MEMBERS and 2 * n_new > np.count_nonzero(inside):
                return True
        return False

    def _objects_in_view(self, feature_ids):
        """How many objects of the last model still have an object's worth of these features."""
        return int(self._objects_with_members(feature_ids).size)

    def _objects_with_members(self, feature_ids):
        """Ids of the objects of the last model that still have an object's worth of these features."""
        prev = self._member_labels(feature_ids)
        counts = np.bincount(prev[prev >= 0]) if (prev >= 0).any() else np.zeros(0, np.int64)
        return np.flatnonzero(counts >= _MIN_MEMBERS)

    def _first_model_grace(self):
        """Whether the first model is new enough for the order to follow each window: fits
        over order_persistence frames from it, and at least _GRACE_FITS fits (in real time a
        background fit lands every two or three frames, and the windows that would have
        mended a wrong first count then came too late for a grace counted in frames alone;
        moving-camera features 29: 9 frames of two objects for three, 4 in line)."""
        return self._order is not None and (
            self._fit_frame <= self._order_since + self.order_persistence
            or self._fits_since_order < _GRACE_FITS)

    def _consistent_order(self, labels, orders, feature_ids, T, rigid=None, apart=None, moving=None,
                          robust=None):
        """Labels of the object count kept over time (hysteresis on the per-window model order).

        A change of the number of objects is adopted when successive fits keep asking for it
        (over order_persistence frames or fits; twice as long to drop an object, which stays
        while its features are in view) or at once when the evidence is strong, so that one
        short or noisy window does not merge or split objects.
        """
        orders = dict(orders)
        N = labels.size
        n_fit = int(np.unique(labels[labels >= 0]).size)
        in_view = self._objects_in_view(feature_ids) if self._order is not None else 0
        allow_one = self._order is not None and (self._order == 1 or in_view < self._order)
        k_w, strong, gains, raw, checked = ((n_fit, False, {}, {}, {}) if n_fit <= 1
                                            else self._window_order(orders, N, T, allow_one, rigid, apart, moving, robust))
        if self._order is not None and n_fit > k_w and self._fit_count_counts(n_fit, k_w, raw, allow_one):
            k_w = n_fit
        if self._order is not None and k_w < self._order:
            if in_view < self._order:
                # An object left the view: fewer objects at once (but never below the window's).
                self._left = (self._order, self._frames)
                self._left_members = (self._member_ids.copy(), self._member_obj.copy(),
                                      self._objects_with_members(feature_ids))
                k_w, strong = max(k_w, in_view), True
            elif all((raw if k < self._confirmed else checked).get(k, 0.0) >= self.order_gain
                     for k in range(k_w, self._order)):
                # Every object is still in view (a leaving one with few features left) and
                # still explains its features better than merging it: keep them all (an object
                # never confirmed by strong evidence only while its split is not model mismatch).
                k_w = self._order
        if self._order is not None and k_w > self._order + 1:
            # One object at a time: each added object has to earn its own persistence.
            k_w, strong = self._order + 1, gains.get(self._order, 0.0) >= 4.0 * self.order_gain
        grace = self._first_model_grace()
        if grace:
            self._grace_span = max(self._grace_span, int(T))
        if grace and self._order is not None and k_w > self._order and (
                T < _GRACE_SPAN * self._grace_span
                or (self.camera_model == 'perspective' and T < _GRACE_PERSPECTIVE_SPAN)):
            # A window much shorter than the longest of the first model's grace (many tracks
            # born at once), or under perspective a short one, does not add an object on its
            # own: it is voted on as later ones are (close-ups 91 and 117).
            grace = False
        if self._order is not None:
            self._fits_since_order += 1
        if self._order is None or k_w == self._order or grace:
            # (During the first frames of a model nothing is settled yet: follow the window.)
            if self._order is None:
                self._order_since = self._frames   # when it starts to label (an early first fit saw less)
                self._grace_span = T
            self._order, self._order_vote = k_w, (None, 0, 0)
        else:
            prop, count, first = self._order_vote
            count, first = (count + 1, first) if prop == k_w else (1, self._frames)
            need = self.order_persistence * (1 if k_w > self._order else 2)
            gone = self._order not in orders   # the kept count cannot be fitted any more
            # Persistence in frames, so a slow background fit does not delay the change further
            # (but always at least two fits agreeing).
            lasted = count >= need or (count >= 2 and self._frames - first + 1 >= need)
            # An object that left the view a moment ago coming back (out from behind another)
            # is no new object: it needs no persistence.
            back = (self._order < k_w <= self._left[0] and self._frames - self._left[1] <= self.F
                    and self._returning(feature_ids, orders[k_w][0] if k_w in orders else labels))
            lasted = lasted or back
            if (lasted and not strong and not gone and k_w < self._order <= in_view
                    and k_w in orders and self._merge_unproven(feature_ids, orders[k_w][0])):
                lasted = False
            if lasted or strong or gone:
                self._order, count = k_w, 0
            self._order_vote = (k_w, count, first)
        self._confirmed = min(self._confirmed, self._order)
        if self._order == n_fit or self._order not in orders:
            return labels
        return orders[self._order][0]

    def _collect(self, wait=False):
        """Adopt the background fit if it has finished (or once it finishes, with wait)."""
        if self._pending is None:
            return False
        future, meta = self._pending
        if not (wait or future.done()):
            return False
        self._pending = None
        try:
            outcome = future.result()
        except Exception as exc:       # the fit process died (BrokenProcessPool) or was cancelled
            outcome = RuntimeError(f'background fit failed: {type(exc).__name__}: {exc}')
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
        return self._adopt(outcome, meta)

    def flush(self):
        """Wait for a background fit in flight and adopt it; True if a model was adopted."""
        return self._collect(wait=True)

    def close(self):
        """Stop the background thread or process (a fit in flight is cancelled or awaited)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._pending = None

    def _member_labels(self, feature_ids):
        """Object id each feature got in the last segmentation, -1 if it was not part of it."""
        return _labels_of(self._member_ids, self._member_obj, feature_ids)

    def _label(self, X, run, cols, cur_ids):
        """Labels of the newest frame's features and each object's subspace {id: (mean, basis, noise, cols)}."""
        labels = self._member_labels(cur_ids)
        cur_run = run[cols]
        L = min(max(self._fit_frames, self.min_track_frames), self.window.fill)
        W = np.concatenate([X[-L:, :, 0], X[-L:, :, 1]], axis=0)   # 2L x N, eq. 1
        bases = {}
        for obj in np.unique(labels[labels >= 0]):
            members = cols[(labels == obj) & (cur_run >= L)]
            if members.size < _MIN_MEMBERS:
                continue
            # (3-D also under 'perspective': a feature joins an object between fits only on the
            # affine model's test, which measured slightly better than the fit's 4-D one.)
            bases[int(obj)] = (*_affine_basis(W[:, members], 3, self.noise_floor), members)
        todo = np.flatnonzero((labels < 0) & (cur_run >= self.min_assign_frames))
        if todo.size == 0 or not bases:
            return labels, bases, W
        objs = np.array(sorted(bases))
        lengths = np.minimum(cur_run[todo], L)
        _, rms = self._misfits(W, X, lengths, cols[todo], [bases[o] for o in objs])
        best = rms.argmin(axis=0)
        accept = rms[best, np.arange(todo.size)] <= self.assign_threshold
        labels = labels.copy()
        labels[todo[accept]] = objs[best[accept]]
        labels = self._label_over_own_span(labels, todo[~accept], W, X, cur_run, cols, L)
        return labels, bases, W

    def _label_over_own_span(self, labels, todo, W, X, cur_run, cols, L):
        """Labels after a second test of the tracks `todo` (indices into this frame's) that fit no
        object's subspace over the model's span: against each object's subspace over the track's
        own span, fitted on every labelled track that covers it.

        An object's model members are the tracks its fit saw whole; when they are a fragment of
        it (the part of an entering box in view then: one face, nearly flat) their 3-D subspace
        lacks the direction of the faces that came into view since, whose tracks then fit
        nothing until the next fit takes them in: enter-leave images seed 66 with fits 10
        frames late (a loaded machine) left up to 35 of the box's tracks unassigned for 18
        frames. Spans shorter than min_track_frames are left to the first test.
        """
        lengths = np.minimum(cur_run[todo], L)
        long_enough = lengths >= self.min_track_frames
        todo, lengths = todo[long_enough], lengths[long_enough]
        if todo.size == 0:
            return labels
        out = labels.copy()
        labelled = np.unique(labels[labels >= 0])
        for l in np.unique(lengths):
            rows = np.r_[L - l:L, 2 * L - l:2 * L]                 # the last l frames of W (eq. 1)
            Wl = W[rows]
            fits, objs = [], []
            for obj in labelled:
                members = cols[(labels == obj) & (cur_run >= l)]
                if members.size >= 2 * _MIN_MEMBERS:
                    fits.append((*_affine_basis(Wl[:, members], 3, self.noise_floor), members))
                    objs.append(int(obj))
            if not fits:
                continue
            part = todo[lengths == l]
            _, rms = self._misfits(Wl, X, np.full(part.size, l), cols[part], fits)
            best = rms.argmin(axis=0)
            accept = rms[best, np.arange(part.size)] <= self.assign_threshold
            out[part[accept]] = np.array(objs)[best[accept]]
        return out

    def _misfits(self, W, X, lengths, columns, fits):
        """(e2, rms) of window columns against each object's fit (mean, basis, noise, member
        columns), both (objects, features): the squared subspace distance over each column's
        last `lengths` frames (_subspace_residuals), and its rms per coordinate in that object's
        noise, inf where the feature moves unlike the object's members (_moves_as)."""
        e2 = _subspace_residuals(W, lengths, columns, fits)
        noise = np.array([f[2] for f in fits])
        rms = np.sqrt(e2 / (2 * lengths)[None, :]) / noise[:, None]
        rms[~self._moves_as(X, columns, [f[3] for f in fits])] = np.inf
        return e2, rms

    def _moves_as(self, X, cols, member_cols, steps=3):
        """(objects, features) whether each feature (window column cols) moves in the image as
        each object's members (member_cols) do over the last `steps` frames: its mean step
        within _VELOCITY_GATE_FACTOR times (the spread of the members' steps about their
        neighbours', _velocity_field, plus the feature's own step noise when it was seen over
        fewer steps), plus _VELOCITY_GATE_SLACK px/frame, of the members' step near it (True
        where either is unknown).

        (About one median step for the whole object, as before, the near box of occlusion seed
        156 spread 1.6 px/frame, and the far box's tracks coming out beside it at 3.8 px/frame
        from that median passed as its own; its neighbours' steps spread 0.7. Feature tracks at
        fit lag 3: occlusion + enter-leave 140..159 29 -> 31 of 40 pass, mean misclassification
        0.89 -> 0.76 %.)

        A track a few frames long has few rows for the subspace test, and one object's 3-D
        affine subspace over 3-5 frames takes in nearly any track that moves linearly: the far
        box's tracks coming out from behind the near one (0.3 px/frame against 4) passed as the
        near box's. Left unassigned, they soon form an object of the fit, which takes the far
        box's id back (_rejoin_hidden). Occlusion feature tracks, seeds 41, 42, 45: 1.94 /
        1.83 / 1.86 -> 0.78 / 1.40 / 0.83 %; with fits landing 3 frames late (real time's
        cadence, bench/offline_scenes.py --fit-lag 3) 41 and 42 3.39 / 2.81 % and a switch ->
        1.33 / 2.73 %, none."""
        step = np.diff(X[-steps - 1:], axis=0)                    # (steps, N, 2)
        seen = np.isfinite(step).all(axis=2)
        n = seen.sum(axis=0)
        with np.errstate(invalid='ignore'):
            v = np.where(seen[..., None], step, 0.0).sum(axis=0) / n[:, None]
        out = np.ones((len(member_cols), cols.size), bool)
        where = X[-1]
        # A track seen over fewer steps than the members' has a noisier mean step. (Its
        # tracker's std, when X is the window's.)
        window_sigma = self.window.sigma
        sigma = (np.nan_to_num(window_sigma[cols], nan=SIGMA_FLOOR) if window_sigma.size == X.shape[1]
                 else SIGMA_FLOOR)
        own_noise = np.sqrt(2.0) * sigma * np.maximum(1.0 / np.maximum(n[cols], 1) - 1.0 / steps, 0.0)
        for j, members in enumerate(member_cols):
            members = members[(n[members] > 0) & np.isfinite(where[members]).all(axis=1)]
            if members.size < _MIN_MEMBERS:
                continue
            predicted, spread = _velocity_field(where[members], v[members], where[cols])
            dist = np.linalg.norm(v[cols] - predicted, axis=1)
            dist = np.where(np.isfinite(dist), dist, 0.0)
            out[j] = ~(dist > _VELOCITY_GATE_FACTOR * (spread + own_noise) + _VELOCITY_GATE_SLACK)
        return out

    def _label_young(self, labels, cur_run, check, W, cols, bases, X):
        """Labels of features too young for the subspace test: the object most probable given
        where they are and, from their second frame on, how they last moved.

        Prior: the object shares of their k nearest labelled image neighbours (add-half
        smoothing). Likelihood, for a track seen in two frames or more: its distance in the rows
        of those frames of W from each object's affine subspace (for two frames, the affine
        epipolar constraint of two views, one equation), Gaussian in that object's noise. An
        object the track does not fit (assign_threshold) or moves unlike (_moves_as) is out. A
        feature takes the most probable object when its posterior reaches young_confidence,
        else stays -1.
        """
        young = np.flatnonzero((labels < 0) & (cur_run < self.min_assign_frames))
        # Tracks that have moved first, then the newborn, whose neighbours they then are: an
        # object coming into view is young all over, and its newborn tracks' nearest labelled
        # neighbours would otherwise all lie on the object beside it.
        for part in (young[cur_run[young] >= 2], young[cur_run[young] < 2]):
            if part.size:
                labels = self._vote_young(labels, part, cur_run, check, W, cols, bases, X)
        return labels

    def _vote_young(self, labels, young, cur_run, check, W, cols, bases, X):
        """_label_young for the features `young` (indices into this frame's): labels updated."""
        k = self.spatial_neighbours
        known = np.flatnonzero(labels >= 0)
        if k < 1 or known.size < k:
            return labels
        objs = np.unique(labels[known])
        uv = np.column_stack([check.u, check.v])
        _, nn = cKDTree(uv[known]).query(uv[young], k=k)
        votes = labels[known][nn.reshape(young.size, k)]
        counts = (votes[:, :, None] == objs[None, None, :]).sum(axis=1)
        log_post = np.log((counts + 0.5) / (k + 0.5 * objs.size))
        taken = self._reacquired.inherited(check.ids[young])
        has = np.flatnonzero(np.isin(taken, objs)) if objs.size > 1 else np.zeros(0, np.int64)
        if has.size:
            # A re-detected lost track: its old label against the rest, shared evenly.
            q = self.reacquire_confidence
            log_post[has] += np.where(objs[None, :] == taken[has, None], np.log(q),
                                      np.log((1 - q) / (objs.size - 1)))
        moving = np.flatnonzero(cur_run[young] >= 2)
        misfit = np.zeros((young.size, objs.size))
        tested = np.flatnonzero([int(o) in bases for o in objs])
        if moving.size and tested.size:
            lengths = np.minimum(cur_run[young[moving]], W.shape[0] // 2)
            fits = [bases[int(objs[j])] for j in tested]
            # (_label's tests too: the rms in each object's noise, and its velocity gate.) An
            # object with too few long tracks for a subspace passes untested: the few left of
            # one coming back from behind another (its new tracks, born beside the occluder's
            # edge, would otherwise take the occluder's label from their neighbours' vote).
            e2, rms = self._misfits(W, X, lengths, cols[young[moving]], fits)
            # (The likelihoods rank the objects only when each has one: else the prior does.)
            if tested.size == objs.size:
                for j, (_, U, noise, _) in zip(tested, fits):
                    dof = np.maximum(2 * lengths - U.shape[1], 1)
                    log_post[moving, j] += -0.5 * e2[j] / noise ** 2 - dof * np.log(noise)
            misfit[np.ix_(moving, tested)] = rms.T
        # The posterior only ranks the objects in view: one the track does not fit or moves
        # unlike (_label's tests) is out, and a track no object passes (an entering object's,
        # say) stays unassigned.
        passes = misfit <= self.assign_threshold
        log_post = np.where(passes, log_post, -np.inf)
        some = passes.any(axis=1)
        log_post[some] -= log_post[some].max(axis=1, keepdims=True)
        post = np.exp(log_post)
        post[some] /= post[some].sum(axis=1, keepdims=True)
        best = np.argmax(post, axis=1)
        accept = some & (post[np.arange(young.size), best] >= self.young_confidence)
        labels = labels.copy()
        labels[young[accept]] = objs[best[accept]]
        return labels

    def _pose_from_model(self, model, check, in_obj, obj, kept=False):
        """newest_pose of the object's features in this frame from its cached shape, None if it no longer fits.

        A model kept while its object hides (kept; see _weaker_than) poses from as few as
        _POSE_MEMBERS of its points, a flat set of them too, from the last published rotation,
        and takes in the object's newer tracks (_extend_model). From as few as
        _KEPT_POSE_POINTS while the object has fewer than _KEPT_FEW_TRACKS tracks in view: the
        last of a box leaving the view, whose window fit (one face of 8 tracks) is worse.
        (Enter-leave features 181: from 5 points, 1.5 deg over 30 frames; that fit jumped 3 deg
        in two frames and set the filter's rate, at which the box turned on 1.8 deg a frame
        where it turns 0.6: 6.5 deg. Not so a box back from behind another: its 73 new tracks
        fit it better than 5 old points, occlusion 65 2.8 -> 3.1 deg from those.)
        """
        n_obj = int(in_obj.sum())
        kept = kept or model.kept
        prior = None
        if kept:
            _, published = self.pose_chains.published(obj)
            prior = published[-1] if published.size else None
            least = _KEPT_POSE_POINTS if prior is not None and n_obj < _KEPT_FEW_TRACKS else _POSE_MEMBERS
        else:
            least = max(_POSE_MEMBERS, int(np.ceil(0.5 * model.ids.size)))
        try:
            inc = newest_pose(model, check.ids[in_obj], check.u[in_obj], check.v[in_obj], self._pose_camera,
                              min_points=least, prior=prior)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            inc = None
        bound = self.pose_residual_factor * model.residual + model.sigma
        if kept and prior is not None and (inc is None or inc[3] < least):
            # Too few of the shape's own points left for newest_pose: the newer tracks the
            # kept frames were adjusted with pose the frame (_pose_from_extension).
            return self._pose_from_extension(obj, model, check, in_obj, prior, bound)
        if inc is None or inc[3] < (least if kept else 0.5 * n_obj) or not np.all(np.isfinite(inc[0])):
            return None
        if kept:
            # Adjusted with the object's newer tracks, the frame is judged by how they all fit:
            # the few points of the shape left in view may fit a drifting pose well enough.
            # Not so half the points of the fit the shape came from: they pose the frame on
            # their own when newer tracks that never joined the shape misfit it (tracks born
            # on an occluding edge slide along it; occlusion images seed 101 lost its far
            # box's kept shape so). A shape that took in many (half as many as the fit's
            # own) drifts with them: refitted (moving-camera features 66: 2.4 -> 3.7 deg kept).
            plain = inc
            inc = self._extend_model(obj, model, check, in_obj, inc)
            if (inc[2] > bound and plain[2] <= bound
                    and plain[3] >= max(_POSE_MEMBERS, 0.5 * model.fit_ids.size)
                    and model.ids.size - model.fit_ids.size < 0.5 * model.fit_ids.size):
                inc = plain
        return inc if inc[2] <= bound else None

    def _pose_from_extension(self, obj, model, check, in_obj, prior, bound):
        """The newest frame of a kept model whose own points have (almost) all left the view,
        posed by adjusting it with the model's recorded frames and the object's newer tracks
        (_extend_model), from the last published rotation `prior`; None when too few of those
        tracks were seen in the recorded frames or they fit worse than `bound` px rms.

        The newer tracks' points are triangulated from the recorded frames, which the shape's
        own points fixed while they were in view, so they carry its gauge on. (Occlusion
        features seed 250: the far box's kept shape had 11, 9, 8, 6, then 2 of its points in
        view as it went behind the near one, while the tracks born on its visible face (40)
        were too young or turned too little to join the shape. Without its shape it was posed
        from window fits of that one face over 7-8 frames and drifted 11 deg in 10 frames.)
        """
        if not model.frames or int(in_obj.sum()) < _POSE_MEMBERS:
            return None
        ids, u, v = check.ids[in_obj], check.u[in_obj], check.v[in_obj]
        last_stamp, _, scale, c_last = model.frames[-1]
        row = int(np.searchsorted(self.window.stamps, last_stamp))
        if row >= self.window.stamps.size or self.window.stamps[row] != last_stamp:
            return None
        before = self.window.trajectories(ids)[row]              # (n, 2) in the last recorded frame
        moved = np.isfinite(before).all(axis=1)
        if moved.sum() < _POSE_MEMBERS:
            return None
        # The image offset moves with the tracks seen in both frames.
        shift = np.median(np.column_stack([u, v])[moved] - before[moved], axis=0)
        c = np.asarray(c_last, float) + shift
        # (newest_pose may have set the scale of a pose it then failed to give.)
        model.scale = float(scale)
        depth = 1.0 if self._pose_camera == 'orthographic' else 1.0 / float(scale)
        seed = (np.asarray(prior, float), np.array([u.mean(), v.mean(), depth]), np.inf, 0)
        inc = self._extend_model(obj, model, check, in_obj, seed, offset=c)
        if not (np.isfinite(inc[2]) and inc[2] <= bound and np.all(np.isfinite(inc[0]))):
            del model.frames[-1:]
            return None
        return inc

    def _record_pose(self, obj, stamp, inc, model, check, in_obj):
        """Publish the rotation newest_pose found from model (inc), with its information."""
        info = (model_information(model, inc[0], check.ids[in_obj], inc[2], self._pose_camera)
                if self.pose_chains.smoother is not None else None)
        return self.pose_chains.record(obj, stamp, inc[0], info, smooth=self._smooths(obj))

    def _smooths(self, obj):
        """Whether obj's published rotation is the pose filter's (pose_accel_std, hiding_accel_std)."""
        return self._smooth_all or self._hiding(obj)

    def _extend_model(self, obj, model, check, in_obj, inc, offset=None):
        """Record this frame's pose (inc, newest_pose's) in a kept model, adjust the frames it
        recorded together with the object's newer tracks (adjust_kept_frames), and return inc
        with the adjusted rotation and the rms error of all those tracks in this frame; inc as
        it was when there is nothing to adjust. Features born on the part still in view while
        the rest is hidden so join the shape, which would otherwise have too few points to pose
        the object once those of the fit it came from are gone. offset: the frame's image
        offset c, for a frame seeded without the shape's points (_pose_from_extension)."""
        ids, u, v = check.ids[in_obj], check.u[in_obj], check.v[in_obj]
        c = frame_projection(model, inc[0], ids, u, v)[1] if offset is None else offset
        model.frames.append((int(check.stamp), inc[0], float(model.scale), c))
        del model.frames[:-self.F]
        # Only frames still in the window have their tracks there.
        stamps = np.array([f[0] for f in model.frames])
        rows = np.searchsorted(self.window.stamps, stamps)
        ok = rows < self.window.stamps.size
        ok[ok] = self.window.stamps[rows[ok]] == stamps[ok]
        model.frames = [f for f, k in zip(model.frames, ok) if k]
        use = np.union1d(model.ids, ids)
        out = adjust_kept_frames(model, use, self.window.trajectories(use)[rows[ok]],
                                 fixed_scale=self._pose_camera == 'orthographic', min_frames=_EXTEND_FRAMES,
                                 max_rms=self.pose_residual_factor * model.residual + model.sigma,
                                 accel_std=self._kept_accel_std(obj, model), frame_period=self.window.frame_period())
        if out is None:
            return inc
        model.scale = out[1]
        return out[0], inc[1], out[3], inc[3]

    def _kept_accel_std(self, obj, model):
        """The acceleration std of obj's kept model (ShapeModel.accel_std), set on its first
        kept frame from the rotations published for obj so far (see _KEPT_ACCEL_FACTOR)."""
        if model.accel_std is None:
            stamps, published = self.pose_chains.published(obj)
            period = self.window.frame_period()
            level = acceleration_level(stamps, published, period) if period and stamps.size else None
            model.accel_std = (_KEPT_ACCEL_MAX if level is None else
                               float(np.clip(_KEPT_ACCEL_FACTOR * level, _KEPT_ACCEL_MIN, _KEPT_ACCEL_MAX)))
        return model.accel_std

    def _weaker_than(self, obj, model, R_w, motion, win_stamps, member_ids, depth):
        """Whether the object's cached shape should pose it rather than this window fit: the
        fit is general and its tracks show depth (`depth`, _depth_info; None for any other fit)
        less than _WEAKER_DEPTH of the shape's, or
        the object has lost a share _HIDING of the features in view it had at most over the
        last F frames (it is being hidden or leaving the view) and the fit is missing, not
        general, or over much fewer frames or tracks than the fit the shape came from."""
        if depth is not None and depth < _WEAKER_DEPTH * model.depth_info:
            return True
        if self._flat_view_of_body(model, motion):
            return True
        if not self._hiding(obj):
            # Back in view, a kept shape yields to a general fit that fixes depth as well.
            return model.kept and (R_w is None or motion is None or motion.degenerate != 'general')
        # (Fewer tracks that show more depth than the shape's fit did are not weaker: a leaving
        # box's tracks over a span that sees it turn further, enter-leave 121.)
        return (R_w is None or motion is None or motion.degenerate != 'general'
                or win_stamps.size < _WEAKER_SPAN * model.span
                or (member_ids.size < _WEAKER_TRACKS * model.ids.size
                    and not (depth is not None and depth >= _STRONGER_DEPTH * model.depth_info)))

    def _flat_view_of_body(self, model, motion):
        """Whether a window fit under weak perspective is flat (section 8) where the object's
        cached shape came from a general fit: a body whose tracks over the span lie on the one
        face that came into view first, or turn too little for the rank test (section 9) to
        see their depth. The plane's fit leaves its tilt open (and under weak perspective has
        no longer fit over the pose history): enter-leave feature tracks seed 216, the entering
        box's plane fits of 66 tracks over 17 frames were 13-16 deg off within the span, and
        its 10-frame rotation error over frames 20-40 was 6.5 deg (median). Its 3-D shape
        poses it instead, taking in its new tracks as a hiding object's shape does: 1.4 deg.
        (Under orthography a plane's fit is redone over the pose history instead.)"""
        return (self._pose_camera == 'weak-perspective' and motion is not None
                and motion.degenerate == 'planar' and model.depth_info is not None)

    def _depth_info(self, member_ids, stamps, sigma):
        """depth_information of the complete tracks member_ids over those of `stamps` where all are seen."""
        hist = self._pose_window if self._pose_window is not None else self.window
        rows = np.isin(hist.stamps, stamps)
        X = hist.trajectories(member_ids)[rows]
        return depth_information(X[np.isfinite(X).all(axis=(1, 2))], sigma)

    def _holds_plane_branch(self, obj, stamps, R_w, anchor=None):
        """Whether a plane's window rotations R_w (at stamps) are set aside (the plane turns on
        at its recent rate, update with extrapolate): they misfit the published ones over
        their common frames by more than _PLANE_BRANCH_COST (at the gauge and mirror the
        chain's update would choose), and fewer than _PLANE_HOLD_FRAMES frames in a row were
        set aside.

        Under an affine camera each frame of a plane has two tilt branches (section 8); within
        a window the fit follows one smoothly (shape_motion._continuous_mirrors), but the next
        window may take the other over part of its frames, and the published rotation jumps
        15-20 deg in a frame where the plane turns 0.3 deg (planar-linear seed 21, transparent
        seed 16). Such a window is set aside; a run of them means the fits agree on a branch
        the chain has not, and it follows them.
        """
        held, held_stamps = self._plane_held.get(obj, (0, ()))
        # (Judged on the frames published from fits: a held frame repeats the one before it.)
        fitted = ~np.isin(stamps, held_stamps)
        fitted[-1] = True
        cost = self.pose_chains.overlap_cost(obj, stamps[fitted], R_w[fitted], anchor)
        if cost is not None and cost > _PLANE_BRANCH_COST and held < _PLANE_HOLD_FRAMES:
            self._plane_held[obj] = (held + 1, np.append(held_stamps, stamps[-1])[-self.F:])
            return True
        self._plane_held[obj] = (0, held_stamps)
        return False

    def _jumps(self, obj, stamps, R_w, anchor=None):
        """Whether a window fit would turn obj's published rotation in one frame by more than
        _POSE_JUMP_DEG beyond its mean turn a frame over the last _JUMP_RATE_FRAMES published;
        then the object turns on at its recent rate (update with extrapolate), for at most
        _PLANE_HOLD_FRAMES frames in a row. (Asked only of the fits _asks_jump names: a long
        fit's or one in full view's large step is mostly the chain mended. Asked of every fit,
        transparent seed 19's plane went 0.9 -> 3.7 deg, three-bodies 6 1.1 -> 3.0; of hiding
        objects' fits of any span, the leaving box of enter-leave 26 1.4 -> 13.6.)

        A fit of the few tracks left of a hiding object, or of the first frames of one coming
        back, can be far off and be chained onto published frames that were held: occlusion
        seed 11's far box turned 13 deg in a frame where it turns 0.3, from 7 tracks over 8
        frames, and kept the offset after it came back.
        """
        held = self._jump_held.get(obj, 0)
        last, _ = self.pose_chains.published(obj)
        # (The chain's recent turn, not the fit's own: a fit that far off jumps within itself.)
        turn = self.pose_chains.mean_turn(obj, _JUMP_RATE_FRAMES)
        if held >= _PLANE_HOLD_FRAMES or turn is None or stamps.size < 2 or last[-1] != stamps[-2]:
            self._jump_held[obj] = 0
            return False
        step = self.pose_chains.step_deg(obj, stamps, R_w, anchor)
        jumps = step is not None and step > np.degrees(np.linalg.norm(turn)) + _POSE_JUMP_DEG
        self._jump_held[obj] = held + 1 if jumps else 0
        return jumps

    def _asks_jump(self, obj, span, weaker, model=None):
        """Whether a fit of obj over `span` frames is checked for a jump (_jumps): obj is hiding,
        and the fit is short (_JUMP_SPAN), or was judged weaker than obj's cached shape `model`
        (_weaker_than) and stands only because that shape no longer poses the frame, or spans
        fewer frames than the fit that shape came from.

        Enter-leave feature tracks, seed 27: the leaving box's shape failed to pose 15 of its
        last 17 frames, and fits of its last 42 -> 6 tracks over 37-51 frames took their turn,
        each step 9-11 deg where it turns 0.3 (median 21.7 deg; 11.6 held). Images, seed 26:
        4.3 -> 0.8 deg. Occlusion feature tracks, seed 3: a fit of the far box's 33 tracks left
        over 37 frames, not weaker than its shape from 58, turned it 8.9 deg in a frame where it
        turns 0.3 (median 5.2 -> 2.5 deg held).
        """
        return self._hiding(obj) and (span <= _JUMP_SPAN or weaker
                                      or (model is not None and span < model.span))

    def _hiding(self, obj):
        """Whether obj has lost a share _HIDING of the most features it had in view over the last F frames."""
        counts = self._view_counts.get(obj)
        return bool(counts) and counts[-1] <= (1.0 - _HIDING) * max(counts)

    def _long_window(self, obj_ids, need, span, degenerate, R_short, obj=None):
        """window_motion of an object over the longest span of the pose history that `need` of its
        features cover (or, when its fit is of another degeneracy than the window's, the
        longest of that span cut by thirds whose fit is of the window's), if longer than `span`, agreeing
        with the window fit's rotation R_short over the window: (R_w, t, motion, stamps, ids,
        sigma) or None.

        One window sees an object turn little, which fixes its depths (and a plane's tilt,
        section 8) poorly; a longer span fixes them better, unless the tracks that cover it are
        a flatter part of the body (one face of a box), or a plane's tilt branch was chosen
        differently over the longer span (it turned through the fronto-parallel view) and the
        rotations published for obj so far fit the window's branch better
        (RotationChains.overlap_cost): then the window's fit stands.
        """
        hist = self._pose_window
        if hist is None or hist.fill <= span:
            return None
        X = hist.trajectories(obj_ids)
        run = run_lengths(X)
        long_span = int(np.sort(run)[::-1][need - 1])
        while True:
            if long_span <= span:
                return None
            keep = run >= long_span
            sigma = window_sigma(hist.sigma[np.searchsorted(hist.ids, obj_ids[keep])])
            try:
                R_w, t, motion = window_motion(X[-long_span:, keep], self._pose_camera, sigma,
                                               return_motion=True)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                return None
            if R_w is None or not np.all(np.isfinite(t)):
                return None
            if motion.degenerate == degenerate:
                break
            # A thin body (a rod) the window calls flat shows its thickness over a long span,
            # where a general fit of it is off by tens of degrees: the longest span over which
            # it stays as the window saw it (shorter by a third each time).
            long_span = (2 * long_span) // 3
        if R_short is not None and relative_rotation_error_deg(
                R_w[-span], R_w[-1], R_short[0], R_short[-1]) > _LONG_AGREEMENT_DEG:
            # The two fits took different tilt branches of a plane: the longer span stands only
            # when the rotations published so far bear it out better than the window's fit.
            if obj is None:
                return None
            c_long = self.pose_chains.overlap_cost(obj, hist.stamps[-long_span:], R_w)
            c_short = self.pose_chains.overlap_cost(obj, self.window.stamps[-span:], R_short)
            if c_long is None or c_short is None or not c_long < c_short:
                return None
        return R_w, t, motion, hist.stamps[-long_span:], obj_ids[keep], sigma

    def _remember_track_objects(self, ids, labels):
        """Each labelled feature's object, kept while the pose history holds its track (a
        plane's fit over the history takes in the tracks it had there: _plane_over_history,
        under an orthographic camera only, so only then kept)."""
        if self._pose_window is None or not self.compute_poses or self._pose_camera != 'orthographic':
            return
        labelled = labels >= 0
        self._track_objects.update(zip(ids[labelled].tolist(), labels[labelled].tolist()))
        held = self._pose_window.ids
        if len(self._track_objects) > 2 * held.size + 64:
            gone = set(self._track_objects) - set(held.tolist())
            for i in gone:
                del self._track_objects[i]

    def _history_tracks(self, obj, member_ids):
        """(ids, X (F, P, 2), seen (F, P), base (P,)) over the pose history: the window fit's
        tracks member_ids (base) and every other track last labelled obj that the history
        holds over _PAST_TRACK_FRAMES frames or more (gone since, or too young for the fit)."""
        past = np.array([i for i, o in self._track_objects.items() if o == obj], np.int64)
        # The members first, in their order (the fit's shape columns stay theirs).
        ids = np.concatenate([member_ids, np.setdiff1d(past, member_ids)])
        X = self._pose_window.trajectories(ids)
        seen = np.isfinite(X).all(axis=2)
        base = np.arange(ids.size) < member_ids.size
        keep = base | (seen.sum(axis=0) >= _PAST_TRACK_FRAMES)
        return ids[keep], X[:, keep], seen[:, keep], base[keep]

    def _plane_over_history(self, obj, member_ids, span, motion, sigma):
        """A plane's window fit `motion` of its tracks member_ids over the last `span` frames,
        redone over every frame of the pose history with every track it had there
        (_history_tracks; history_fit.plane_history_motion; orthographic
        only: under weak perspective each frame's scale frees its constraint):
        (R_w, translations, motion, stamps, ids) or None if the history is no longer than the
        span, the window's shape is a strip (_PLANE_MIN_ASPECT) or the fit over the history
        reprojects worse (_HISTORY_RESIDUAL)."""
        hist = self._pose_window
        if hist is None or hist.fill <= span or _in_plane_aspect(motion.shape) < _PLANE_MIN_ASPECT:
            return None
        ids, X, seen, base = self._history_tracks(obj, member_ids)
        complete = seen[:, base].all(axis=1)
        if complete.sum() < 3 or not complete[-1]:
            return None
        try:
            over = plane_history_motion(X, affine_shape(X[complete][:, base], rank=2), base,
                                        sigma=float(np.median(sigma)))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return None
        stands = _standing_history_fit(over, span, motion)
        return None if stands is None else (*stands, hist.stamps[over[1]], ids)

    def _over_history(self, member_ids, span, motion, sigma):
        """The general fit `motion` of an object's tracks member_ids over the last `span` frames,
        redone over every frame of the pose history where enough of them are seen
        (history_fit.history_motion): (R_w, translations, motion, stamps) or None if the
        history is no longer than the span or the fit over it reprojects worse. (With the
        other tracks it had there too, as a plane's fit takes them: 133 -> 133 of 144 feature
        runs at fit lag 3, entering boxes of enter-leave 125 and 130 mended, 208's and
        occlusion 4's far box lost; not kept.)"""
        hist = self._pose_window
        if hist is None or hist.fill <= span:
            return None
        X = hist.trajectories(member_ids)
        complete = np.isfinite(X).all(axis=(1, 2))
        if complete.sum() < 3 or not complete[-1]:
            return None
        try:
            over = history_motion(X, affine_shape(X[complete]), self._pose_camera,
                                  sigma=float(np.median(sigma)))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return None
        stands = _standing_history_fit(over, span, motion)
        return None if stands is None else (*stands, hist.stamps[over[1]])

    def _light_pose(self, obj, check, in_obj, translation):
        """(rotation, translation) of obj on a frame the caller is behind on, without a refit:
        from its cached shape if that is a plain one (newest_pose, eq. 4 for M_f), else turned
        on at its recent rate (as for a frame no fit fixes). None when its object has a plain
        shape and has begun to hide: it is then posed in full (_poses), for the shape it will
        be kept with is chosen now. Behind the camera for most frames, a hiding box was kept
        with the shape of a fit 9 frames old (its refits had waited) and went astray: the
        timings of real-time runs replayed offline (bench/replay_timing.py), 30-frame errors,
        enter-leave feature tracks seed 241 5.3 -> 2.8 deg, seed 240 8.8 -> 3.5. (Posing in
        full also an object whose shape no longer fits, or that has none, mended more on those
        timings, transparent images 241 2.5 -> 0.2 deg, but at real time its refits put the
        segmenter further behind: moving-camera features 244, label p50 80 -> 200 ms.)"""
        model = self._pose_models.get(obj)
        if model is not None and not model.kept:
            if self._hiding(obj):
                return None
            inc = self._pose_from_model(model, check, in_obj, obj)
            if inc is not None:
                return self._record_pose(obj, int(check.stamp), inc, model, check, in_obj), inc[1]
        rotation = self.pose_chains.update(obj, self.window.stamps[-1:], None, None, None, extrapolate=True,
                                           smooth=self._smooths(obj))
        if model is not None and model.scale:
            # The image centroid at the relative depth of the shape's last scale, 1 / s, as
            # the fits publish it (published_translations).
            depth = 1.0 if self._pose_camera == 'orthographic' else 1.0 / model.scale
            translation = np.array([translation[0], translation[1], depth])
        return rotation, translation

    def _poses(self, X, run, cols, labels, object_ids, bases, check, light=False):
        """Rotation and translation at the newest frame of every object in labels, ascending id.

        Per object: shape and motion (C-K section 2.2) of its tracks over the longest span that
        half of them (at least _POSE_MEMBERS) cover, redone over every frame of the pose history
        that sees enough of them (_over_history), chained onto its earlier rotations; between
        those fits, and while they fix depth less than the one it came from, the newest frame's
        motion from the cached shape (eq. 4 for M_f).
        """
        K = object_ids.size
        rotations = np.tile(np.eye(3), (K, 1, 1))
        translations = np.zeros((K, 3))
        stamps = self.window.stamps
        cur_run = np.minimum(run[cols], self.window.fill)
        min_span = min(3, self.window.fill)
        # One refit due by age per frame, the oldest model first, so that objects take turns.
        known = [int(o) for o in object_ids if int(o) in self._pose_models] if self.compute_poses else []
        for o in known:
            self._pose_models[o].age += 1
        due_obj = max(known, key=lambda o: self._pose_models[o].age, default=None)
        if due_obj is not None and self._pose_models[due_obj].age < self.pose_refit_every:
            due_obj = None
        for obj in [o for o in self._view_counts if o not in object_ids]:
            del self._view_counts[obj]
        for k, obj in enumerate(object_ids):
            in_obj = labels == obj
            self._view_counts.setdefault(int(obj), deque(maxlen=self.F)).append(int(in_obj.sum()))
            # Fallback for an object too thin to factorise: its image centroid, at the mean depth.
            translations[k] = [check.u[in_obj].mean(), check.v[in_obj].mean(), 1.0]
            if not self.compute_poses:
                continue
            if light:
                lighter = self._light_pose(int(obj), check, in_obj, translations[k])
                if lighter is not None:
                    rotations[k], translations[k] = lighter
                    continue
            model = self._pose_models.get(int(obj))
            if model is not None and _foreign_share(model, check.ids, labels, int(obj)) > _FOREIGN_SHARE:
                # Its fit took in tracks the segmentation has since given to another object:
                # their lever arm bent its shape (a general fit of a plane with another
                # body's tracks, kept as the plane "lost" them: transparent 123, 14.5 deg).
                model = None
                self._pose_models.pop(int(obj), None)
            # (Behind the camera only a hiding object's plain shape gets here, to be refitted:
            # the shape it will be kept with is chosen now, _light_pose.)
            if model is not None and int(obj) != due_obj and not light:
                inc = self._pose_from_model(model, check, in_obj, int(obj))
                if inc is not None:
                    translations[k] = inc[1]
                    rotations[k] = self._record_pose(int(obj), int(stamps[-1]), inc, model, check, in_obj)
                    continue
            self._pose_models.pop(int(obj), None)
            runs = np.sort(cur_run[in_obj])[::-1]
            need = max(_POSE_MEMBERS, int(np.ceil(0.5 * runs.size)))
            R_w = motion = member_ids = plane_over = None
            sigma = SIGMA_FLOOR
            if runs.size >= need and runs[need - 1] >= min_span:
                span = int(runs[need - 1])
                members = cols[in_obj & (cur_run >= span)]
                member_ids = self.window.ids[members]
                sigma = window_sigma(self.window.sigma[members])
                # A body whose last fit over the pose history was rank 3 is fitted there
                # directly (one factorization, not two); the window's fit is the fallback.
                longer = (self._long_window(check.ids[in_obj], need, span, 'general', None)
                          if int(obj) in self._long_general else None)
                if longer is None:
                    try:
                        R_w, win_t, motion = window_motion(X[-span:, members], self._pose_camera, sigma,
                                                           return_motion=True)
                        translations[k] = win_t[-1]
                    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                        R_w = None
                    win_stamps = stamps[-span:]
                    # A plane under an orthographic camera is fitted over the pose history with
                    # every track it had there, its longest span the fallback. (A plane's longer
                    # span only under an orthographic camera: over it a weak-perspective
                    # camera's scale changes more than one linear trend.)
                    plane = (R_w is not None and motion is not None and motion.degenerate == 'planar'
                             and self._pose_camera == 'orthographic')
                    if plane:
                        plane_over = self._plane_over_history(int(obj), member_ids, span, motion, sigma)
                    if plane_over is None and motion is not None and (motion.degenerate == 'general' or (
                            motion.degenerate == 'planar' and self._pose_camera == 'orthographic')):
                        longer = self._long_window(check.ids[in_obj], need, span, motion.degenerate, R_w,
                                                   obj=int(obj))
                self._long_general.discard(int(obj))
                if plane_over is not None:
                    R_w, win_t, motion, win_stamps, member_ids = plane_over
                    translations[k] = win_t[-1]
                elif longer is not None:
                    R_w, win_t, motion, win_stamps, member_ids, sigma = longer
                    translations[k] = win_t[-1]
                    if motion.degenerate == 'general':
                        self._long_general.add(int(obj))
                if R_w is not None and motion is not None and motion.degenerate == 'general':
                    over = self._over_history(member_ids, win_stamps.size, motion, sigma)
                    if over is not None:
                        R_w, win_t, motion, win_stamps = over
                        translations[k] = win_t[-1]
                if R_w is not None and not np.all(np.isfinite(R_w)):
                    R_w = None
                if not np.all(np.isfinite(translations[k])):
                    translations[k] = [check.u[in_obj].mean(), check.v[in_obj].mean(), 1.0]
            else:
                win_stamps = stamps[-1:]
            # No frame fixes the rotation (too few tracks, or the fit was set aside below):
            # the object turns on at its recent rate rather than stopping.
            unknown = R_w is None and (motion is None or member_ids is None)
            general = R_w is not None and motion is not None and motion.degenerate == 'general'
            depth = self._depth_info(member_ids, win_stamps, sigma) if general else None
            fused = depth or 0.0
            if general and model is not None and self._hiding(int(obj)):
                # A hiding object's fit: its metric averaged with the shapes' before it
                # (metric_fusion; the shape it is kept with then carries its fits in view).
                motion, fused = metric_fusion.fuse(
                    motion, metric_fusion.old_metric(model.ids, model.shape, member_ids, motion.shape),
                    model.fused_weight, fused, self._pose_camera)
                R_w = motion.rotations
                translations[k] = published_translations(motion)[-1]
            weaker = model is not None and self._weaker_than(int(obj), model, R_w, motion, win_stamps,
                                                             member_ids, depth)
            if weaker:
                # The window's tracks fix depth less than the cached shape's did, or most of
                # the object is hidden (behind another, or leaving the view) and the tracks left
                # are flat (one face of a box), far fewer or much shorter than the ones the
                # shape came from: that 3-D shape poses them better than the window fit, a flat
                # one of which an affine camera leaves the tilt open (section 8). Only a hiding
                # object's shape, or that of a body whose fit is flat (_flat_view_of_body), is
                # posed from its last rotation and takes in new tracks.
                keep = self._hiding(int(obj)) or self._flat_view_of_body(model, motion)
                inc = self._pose_from_model(model, check, in_obj, int(obj), kept=keep)
                if inc is not None:
                    model.kept, model.age = model.kept or keep, 0
                    self._pose_models[int(obj)] = model
                    translations[k] = inc[1]
                    rotations[k] = self._record_pose(int(obj), int(stamps[-1]), inc, model, check, in_obj)
                    continue
            # A window longer than the chain's history holds its oldest published frame well
            # inside: relative to it, the window's own rotations are the best estimate there is.
            anchor = 'oldest' if win_stamps.size > self.pose_chains.history else None
            if (R_w is not None and motion is not None and motion.degenerate == 'planar'
                    and self._holds_plane_branch(int(obj), win_stamps, R_w, anchor)):
                R_w, unknown = None, True
            if (R_w is not None and self._asks_jump(int(obj), win_stamps.size, weaker, model)
                    and self._jumps(int(obj), win_stamps, R_w, anchor)):
                R_w, unknown = None, True
                if weaker:
                    # The shape stays, to be tried again on the next frame.
                    self._pose_models[int(obj)] = model
            info = (window_information(motion, self._pose_camera, sigma)
                    if R_w is not None and self.pose_chains.smoother is not None else None)
            rotations[k] = self.pose_chains.update(int(obj), win_stamps, R_w, anchor, info, extrapolate=unknown,
                                                   smooth=self._smooths(int(obj)))
            if R_w is not None:
                model = shape_model(member_ids, motion, rotations[k],
                                    self.pose_chains.last_window, sigma)
                if model is not None:
                    model.span = int(win_stamps.size)
                    model.depth_info = depth
                    model.fused_weight = fused
                    self._pose_models[int(obj)] = model
                    # Its scale now, for posing a flat set of its points later.
                    self._pose_from_model(model, check, in_obj, int(obj))
        if self.compute_poses:
            self.pose_chains.prune(int(stamps[0]))
            for obj in [o for o in self._pose_models if o not in self.pose_chains]:
                del self._pose_models[obj]
        return rotations, translations
