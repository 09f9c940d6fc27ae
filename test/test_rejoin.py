"""An object that comes back from behind another keeps its id and its place in the model order."""
import numpy as np
from scipy.spatial.transform import Rotation

from ms_ros.core.online import OnlineSegmenter

F = 30


def _body_tracks(rng, n, frames, turn, velocity, centre, face=None):
    """(frames, n, 2) orthographic tracks of n points of one box turning about `turn` (rad a
    frame) and translating at `velocity` px a frame, 0.3 px noise; face = 0/1 keeps the
    points on one face (x = -0.5 or +0.5) of the box."""
    P = rng.uniform(-0.5, 0.5, (n, 3))
    if face is not None:
        P[:, 0] = -0.5 if face == 0 else 0.5
    R = Rotation.from_rotvec(np.outer(np.arange(frames), turn)).as_matrix()
    X = np.einsum('fij,pj->fpi', R[:, :2], 120.0 * P)
    X += np.asarray(centre) + np.outer(np.arange(frames), velocity)[:, None, :]
    return X + rng.normal(scale=0.3, size=X.shape)


def _window_with(tracks):
    """A segmenter whose window holds the given {first id: (tracks (F, n, 2), first, last frame)}."""
    seg = OnlineSegmenter(F=F, background='off', compute_poses=False)
    for f in range(F):
        ids, u, v = [], [], []
        for start, (X, first, last) in tracks.items():
            if first <= f <= last:
                ids.append(start + np.arange(X.shape[1]))
                u.append(X[f, :, 0])
                v.append(X[f, :, 1])
        seg.window.push(np.concatenate(ids), np.concatenate(u), np.concatenate(v), stamp=(f + 1) * 33_333_333)
        seg._frames += 1
    return seg


def _occlusion_window(seed=0):
    """A box (ids 0.., one face, seen until frame 19; its other face ids 100.., seen from frame
    13) and a second box (ids 1000.., moving 3 px a frame) in front of it, all frames."""
    rng = np.random.default_rng(seed)
    turn = np.array([0.004, 0.012, 0.002])
    far_a = _body_tracks(np.random.default_rng([seed, 1]), 20, F, turn, (0.2, 0.0), (320, 240), face=0)
    far_b = _body_tracks(np.random.default_rng([seed, 1]), 20, F, turn, (0.2, 0.0), (320, 240), face=1)
    near = _body_tracks(rng, 40, F, np.array([0.03, -0.02, 0.01]), (3.0, 0.5), (200, 260))
    return {0: (far_a, 0, 19), 100: (far_b, 13, F - 1), 1000: (near, 0, F - 1)}


def test_a_new_object_moving_as_a_hidden_one_shares_its_motion_and_as_no_other():
    seg = _window_with(_occlusion_window())
    old, new, near = np.arange(20), 100 + np.arange(20), 1000 + np.arange(40)
    # The two faces of the far box, seen together over frames 13-19 only: each alone is flat.
    assert seg._common_span(new, old) == (13, 7)
    same = seg._joint_misfit(new, old, (13, 7))
    # (Over 7 frames all slow motions span nearly one subspace: the near box misfits the far
    # face by less than assign_threshold, but clearly more than the far box's other face.)
    assert same < 1.0 and seg._joint_misfit(new, near, (13, 7)) > 1.5 * same
    assert seg._shares_motion(new, old, [near])
    # The near box's tracks do not move as the far box's.
    assert not seg._shares_motion(near, old, [new])
    # Nor does a new object that fits another object of the fit just as well (a near tie).
    assert not seg._shares_motion(new, old, [old[:10]])


def test_a_new_object_is_matched_to_a_hidden_one_only_where_that_one_was():
    seg = _window_with(_occlusion_window())
    new = 100 + np.arange(20)
    here = seg.window.trajectories(new)[-1]
    lo, hi = here.min(axis=0), here.max(axis=0)
    seg._footprint = {2: (lo - 10, hi + 10, np.zeros(2), seg._frames - 5),
                      3: (lo + 400, hi + 400, np.zeros(2), seg._frames - 5),
                      # Moving left 20 px a frame: 5 frames on, it is 100 px further left.
                      4: (lo + [100, 0], hi + [100, 0], np.array([-20.0, 0.0]), seg._frames - 5)}
    assert seg._near_footprint(new, 2)
    assert not seg._near_footprint(new, 3)
    assert seg._near_footprint(new, 4)
    seg._footprint[4] = (lo + [100, 0], hi + [100, 0], np.array([20.0, 0.0]), seg._frames - 5)
    assert not seg._near_footprint(new, 4)          # moving the other way
    assert not seg._near_footprint(new, 5)          # no footprint remembered


def test_a_hidden_object_coming_back_takes_its_old_id():
    seg = _window_with(_occlusion_window())
    old, new, near = np.arange(20), 100 + np.arange(20), 1000 + np.arange(40)
    # Object 2 (the far box) went from the model at frame 25; the fit now finds a new object.
    seg.associator.update(np.concatenate([old, near]), np.repeat([0, 1], [20, 40]))
    ids_sel = np.concatenate([new, near])
    fitted = seg.associator.update(ids_sel, np.repeat([0, 1], [20, 40]))
    far_id, near_id = int(fitted[0]), int(fitted[-1])
    assert far_id not in (0, 1) and near_id == 1       # the overlap of ids gives the near box
    here = seg.window.trajectories(new)[-1]
    seg._vanished = {0: seg._frames - 5}
    seg._footprint = {0: (here.min(axis=0), here.max(axis=0), np.zeros(2), seg._frames - 10)}
    out = seg._rejoin_hidden(ids_sel, fitted, {1}, np.zeros(0, np.int64), np.zeros(0, np.int64), 10)
    assert out[:20].tolist() == [0] * 20 and out[20:].tolist() == [near_id] * 40
    assert seg.associator.lookup(new).tolist() == [0] * 20
    # Somewhere else it would have stayed a new object.
    seg._vanished = {0: seg._frames - 5}
    seg._footprint = {0: (here.min(axis=0) + 300, here.max(axis=0) + 300, np.zeros(2), seg._frames - 10)}
    fitted = seg.associator.update(ids_sel, np.repeat([0, 1], [20, 40]))
    out = seg._rejoin_hidden(ids_sel, fitted, {0, 1}, np.zeros(0, np.int64), np.zeros(0, np.int64), 10)
    assert out[:20].tolist() == fitted[:20].tolist()


def test_the_span_a_new_object_is_judged_over_holds_most_of_its_tracks():
    seg = _window_with(_occlusion_window())
    old, new, near = np.arange(20), 100 + np.arange(20), 1000 + np.arange(40)
    # A new object's fit took in 5 of the far box's older tracks: the longest span sees only them.
    mixed = np.concatenate([old[:5], new])
    assert seg._common_span(mixed, near) == (0, 20)
    assert seg._common_span(mixed, near, most_of_a=True) == (13, 7)


def test_an_object_wholly_hidden_comes_back_on_its_image_velocity():
    # The far box's first face is seen until frame 11, its other face only from frame 16:
    # never in view together, so no subspace compares them; the near box moves 3 px a frame.
    tracks = _occlusion_window()
    tracks[0] = (tracks[0][0], 0, 11)
    tracks[100] = (tracks[100][0], 16, F - 1)
    old, new, near = np.arange(20), 100 + np.arange(20), 1000 + np.arange(40)
    ids_sel = np.concatenate([new, near])
    assert _window_with(tracks)._common_span(new, old) is None

    def rejoined(last_velocity, gone_in_this_fit=False):
        seg = _window_with(tracks)
        here = seg.window.trajectories(new)[-1]
        seg.associator.update(np.concatenate([old, near]), np.repeat([0, 1], [20, 40]))
        fitted = seg.associator.update(ids_sel, np.repeat([0, 1], [20, 40]))
        # Gone from the model 10 frames ago, or in this very fit (still in the model before it).
        seg._vanished = {} if gone_in_this_fit else {0: seg._frames - 10}
        seg._footprint = {0: (here.min(axis=0), here.max(axis=0), np.zeros(2), seg._frames - 20)}
        seg._last_velocity = {} if last_velocity is None else {0: np.asarray(last_velocity, float)}
        before = {0, 1} if gone_in_this_fit else {1}
        out = seg._rejoin_hidden(ids_sel, fitted, before, np.zeros(0, np.int64), np.zeros(0, np.int64), 10)
        return out[:20].tolist() == [0] * 20

    assert rejoined((0.2, 0.0))          # it moved as the new object does, and the near box not
    assert rejoined((0.2, 0.0), gone_in_this_fit=True)
    assert not rejoined((2.5, 0.4))      # it moved nearly as the near box does: no clear evidence
    assert not rejoined(None)            # nothing known of how it moved


def test_a_short_track_moving_unlike_an_object_does_not_join_it():
    # The near box moves 3 px a frame, turning slowly; tracks of the far box, uncovered 4
    # frames ago, 0.2 px a frame.
    tracks = _occlusion_window()
    tracks[100] = (tracks[100][0], F - 4, F - 1)
    slow = _body_tracks(np.random.default_rng(5), 40, F, np.array([0.003, -0.002, 0.001]), (3.0, 0.5), (200, 260))
    tracks[1000] = (slow, 0, F - 1)
    seg = _window_with(tracks)
    near = seg.window.ids >= 1000
    X = seg.window.X
    cols_near = np.flatnonzero(near)
    young_far = np.flatnonzero((seg.window.ids >= 100) & (seg.window.ids < 1000))
    assert not seg._moves_as(X, young_far, [cols_near]).any()
    assert seg._moves_as(X, cols_near, [cols_near]).all()
    # Too few members to know how the object moves: no veto. A box turning fast (0.03 rad a
    # frame, 3.6 px a frame across its 120 px) moves its own points apart: no veto either.
    assert seg._moves_as(X, young_far, [cols_near[:3]]).all()
    fast = _window_with(_occlusion_window() | {100: (tracks[100][0], F - 4, F - 1)})
    assert fast._moves_as(fast.window.X, young_far, [cols_near]).all()


def _order_segmenter(monkeypatch, left):
    """A segmenter keeping one object, whose next fit asks for two (not on strong evidence)."""
    seg = OnlineSegmenter()
    seg._order, seg._frames, seg._order_since, seg._confirmed = 1, 100, 0, 1
    seg._fit_frame, seg._fits_since_order = 100, 50          # a model settled long ago
    seg._left = left
    monkeypatch.setattr(seg, '_window_order', lambda *a, **k: (2, False, {}, {}, {}))
    labels = np.repeat([0, 1], 20)
    orders = {1: (np.zeros(40, np.int64), 0.0), 2: (labels, 0.0)}
    return seg, labels, orders


def test_an_object_that_left_the_view_a_moment_ago_comes_back_without_persistence(monkeypatch):
    seg, labels, orders = _order_segmenter(monkeypatch, left=(2, 95))
    out = seg._consistent_order(labels, orders, np.arange(40), 20)
    assert seg.model_order == 2 and np.unique(out).tolist() == [0, 1]
    # Long ago, or never: a second object has to ask for it over order_persistence fits.
    for left in ((2, 100 - F - 1), (0, -1)):
        seg, labels, orders = _order_segmenter(monkeypatch, left=left)
        seg._consistent_order(labels, orders, np.arange(40), 20)
        assert seg.model_order == 1


def test_an_object_that_got_its_own_id_back_from_the_associator_is_not_taken_for_a_hidden_one():
    # Enter-leave features 184, fit lag 1: the entering box merged with the staying one for one
    # fit and split off the next under its own id, from the associator's memory; that id was
    # not in the model before the fit, and the box was taken for the leaving one.
    old, new, near = np.arange(20), 100 + np.arange(20), 1000 + np.arange(40)
    ids_sel = np.concatenate([new, near])

    def rejoin(fresh):
        seg = _window_with(_occlusion_window())
        seg.associator.update(np.concatenate([old, near]), np.repeat([0, 1], [20, 40]))
        seg.associator.update(ids_sel, np.repeat([2, 1], [20, 40]))     # the new tracks as object 2 ...
        seg.associator.update(ids_sel, np.ones(60))                      # ... merged into 1 for a fit
        here = seg.window.trajectories(new)[-1]
        seg._footprint = {0: (here.min(axis=0), here.max(axis=0), np.zeros(2), seg._frames - 10)}
        seg._vanished = {0: seg._frames - 5}
        fresh_from = seg.associator.next_id
        fitted = seg.associator.update(ids_sel, np.repeat([0, 1], [20, 40]))
        assert fitted[:20].tolist() == [2] * 20                          # its own id back from memory
        out = seg._rejoin_hidden(ids_sel, fitted, {1}, np.zeros(0, np.int64), np.zeros(0, np.int64), 10,
                                 fresh_from if fresh else None)
        return out[:20].tolist()

    assert rejoin(fresh=True) == [2] * 20
    assert rejoin(fresh=False) == [0] * 20                               # as any id not in the model was
