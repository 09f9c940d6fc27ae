"""Rotation chaining across windows (gauge and depth mirror) and the per-window motion it chains."""
import dataclasses

import numpy as np
import pytest
import threadpoolctl
from scipy.spatial.transform import Rotation

from ms_ros.core.pose_tracking import (MIRROR_TIE, RotationChains, rotation_gauge, newest_pose, shape_model,
                                      window_motion, window_sigma)
from ms_ros.core.replay_scoring import rotation_angle_deg

threadpoolctl.threadpool_limits(1)
D = np.diag([1.0, 1.0, -1.0])


def true_rotations(n, seed=0):
    """Smooth rotations with out-of-plane turns: R(f) = Exp(w f + a sin(f / 7)) R0."""
    rng = np.random.default_rng(seed)
    w, a = rng.normal(scale=0.02, size=3), rng.normal(scale=0.3, size=3)
    R0 = Rotation.random(random_state=seed).as_matrix()
    f = np.arange(n)[:, None]
    return Rotation.from_rotvec(w * f + a * np.sin(f / 7.0)).as_matrix() @ R0


def relative(R, lag):
    return R[lag:] @ np.swapaxes(R[:-lag], -1, -2)


def chain_windows(R, chains, F=30, obj=3, mirror_every=None, seed=0):
    """Feed windows of exact relative rotations (gauge R_w(0) = I, a random mirror each)."""
    rng = np.random.default_rng(seed)
    out = []
    for f in range(len(R)):
        lo = max(0, f - F + 1)
        Rw = R[lo:f + 1] @ R[lo].T
        if mirror_every is not None and rng.random() < 0.5:
            Rw = D @ Rw @ D
        out.append(chains.update(obj, 1000 + np.arange(lo, f + 1), Rw))
    return np.stack(out)


@pytest.mark.parametrize('anchor', ['oldest', 'all', 'decay'])
def test_chained_rotations_compare_across_windows_despite_gauge_and_mirror(anchor):
    R = true_rotations(90)
    pub = chain_windows(R, RotationChains(history=30, anchor=anchor), mirror_every=1)
    # Relative rotations over the whole window length, and over the whole run, are exact up to
    # one depth mirror for the whole sequence (the affine camera's ambiguity).
    for lag in (30, 89):
        err = rotation_angle_deg(np.swapaxes(relative(pub, lag), -1, -2) @ relative(R, lag))
        mir = rotation_angle_deg(np.swapaxes(D @ relative(pub, lag) @ D, -1, -2) @ relative(R, lag))
        assert min(err.max(), mir.max()) < 1e-6, (err.max(), mir.max())
    # The true motion is far from the identity, so the mirror choice mattered.
    assert rotation_angle_deg(relative(R, 30)).min() > 5
    # The first rotation is the object's pose when first seen: the identity.
    np.testing.assert_allclose(pub[0], np.eye(3), atol=1e-12)


def test_without_mirror_choice_the_chain_would_break():
    R = true_rotations(60, seed=1)
    chains = RotationChains(history=30)
    pub = chain_windows(R, chains, mirror_every=1, seed=2)
    # A chain that ignored the mirror would mix both branches; ours agrees with one of them.
    err = rotation_angle_deg(np.swapaxes(relative(pub, 30), -1, -2) @ relative(R, 30))
    mir = rotation_angle_deg(np.swapaxes(D @ relative(pub, 30) @ D, -1, -2) @ relative(R, 30))
    assert (err.max() < 1e-6) != (mir.max() < 1e-6)


def test_overlap_cost_prefers_the_window_whose_branch_the_published_rotations_follow():
    R = true_rotations(60, seed=3)
    chains = RotationChains(history=30)
    chain_windows(R[:40], chains, mirror_every=1, seed=4)
    stamps = 1000 + np.arange(11, 41)
    same = R[11:41] @ R[11].T
    # Any gauge and the global mirror are free: the published rotations fit them exactly.
    assert chains.overlap_cost(3, stamps, D @ same @ D @ Rotation.random(random_state=5).as_matrix()) < 1e-12
    # A window whose frames from the 20th on took the other tilt branch fits worse.
    switched = same.copy()
    switched[20:] = D @ switched[20:] @ D
    assert chains.overlap_cost(3, stamps, switched) > 0.01
    # No common frames, no cost.
    assert chains.overlap_cost(3, 5000 + np.arange(30), same) is None
    assert chains.overlap_cost(7, stamps, same) is None


def test_a_near_tie_of_the_depth_mirrors_is_broken_by_continuity():
    # Published: a turn of 0.02 rad a frame out of the image plane. A window that fixes depth
    # weakly sees that turn nearly as 0 (-0.001 a frame): both mirrors fit the published
    # frames about as badly, the mirrored one a little better; its newest frame turns on.
    Rx = lambda a: Rotation.from_rotvec([a, 0.0, 0.0]).as_matrix()  # noqa: E731
    stamps = 1000 + np.arange(11)
    chains = RotationChains(history=30)
    for f in range(10):
        chains.record(1, int(stamps[f]), Rx(0.02 * f))
    R_w = np.stack([Rx(-0.001 * f) for f in range(10)] + [Rx(0.20)])
    chain = chains._chains[1]
    costs = {}
    for mirror in (False, True):
        Rm = D @ R_w[:10] @ D if mirror else R_w[:10]
        G = rotation_gauge(Rm, np.stack(list(chain.values())), 'all')
        costs[mirror] = float(np.sum((Rm @ G - np.stack(list(chain.values()))) ** 2))
    assert costs[True] < costs[False] < MIRROR_TIE * costs[True]
    R = chains.update(1, stamps, R_w)
    # The plain branch continues the published turn (a 6.6 deg step, the gauge taking up the
    # window's misfit); the mirrored one, cheaper by a little, would have stepped 16.9 deg.
    assert rotation_angle_deg(R @ Rx(0.18).T) < 8.0
    # Clearly apart, the cheaper mirror wins whatever its step.
    chains = RotationChains(history=30)
    for f in range(10):
        chains.record(1, int(stamps[f]), Rx(0.02 * f))
    R_w = np.stack([Rx(-0.02 * f) for f in range(10)] + [Rx(0.20)])
    R = chains.update(1, stamps, R_w)
    assert rotation_angle_deg(R @ Rx(0.18).T) > 15.0


def test_undetermined_window_holds_the_last_rotation_and_history_is_bounded():
    chains = RotationChains(history=5)
    assert np.array_equal(chains.update(1, [10], None), np.eye(3))   # new and undetermined
    R1 = Rotation.from_rotvec([0.1, 0.2, 0.0]).as_matrix()
    Rw = np.stack([np.eye(3), R1])
    got = chains.update(1, [10, 11], Rw)
    np.testing.assert_allclose(got, R1, atol=1e-12)                  # chained onto frame 10 = I
    np.testing.assert_allclose(chains.update(1, [11, 12], None), R1, atol=1e-12)
    for s in range(13, 20):
        chains.update(1, [s], None)
    stamps, rotations = chains.published(1)
    assert stamps.tolist() == [15, 16, 17, 18, 19] and rotations.shape == (5, 3, 3)
    chains.prune(20)
    assert 1 not in chains
    with pytest.raises(ValueError, match='anchor'):
        RotationChains(anchor='newest')


def test_window_sigma_fills_gaps_and_floors():
    s = window_sigma(np.array([0.01, np.nan, 0.5, 0.3]))
    np.testing.assert_allclose(s, [0.1, 0.3, 0.5, 0.3])
    np.testing.assert_allclose(window_sigma(np.full(2, np.nan)), [1.0, 1.0])


def project(R, P, t, scale=200.0, noise=0.0, seed=0):
    """Scaled orthographic images (F, N, 2) of points P (N, 3) under rotations R (F, 3, 3)."""
    rng = np.random.default_rng(seed)
    cam = np.einsum('fij,nj->fni', R, P) + t[:, None, :]
    return 320 + scale * cam[..., :2] + rng.normal(scale=noise, size=cam[..., :2].shape)


def test_window_motion_recovers_rotation_with_tracker_sigma_and_rejects_outliers():
    rng = np.random.default_rng(3)
    R = true_rotations(30, seed=3)
    P = rng.uniform(-0.5, 0.5, (60, 3))
    t = np.cumsum(rng.normal(scale=0.005, size=(30, 3)), axis=0)
    X = project(R, P, t, noise=0.1)
    truth = R[-1] @ R[0].T
    # The tracker's sigma (0.1 px): with the old default sigma = 1 px the rank test would have
    # called this box translational; the outliers (features of another body) must not spoil it.
    other = project(true_rotations(30, seed=9), rng.uniform(-0.2, 0.2, (5, 3)), t * 0, noise=0.1)
    Rw, tr = window_motion(np.concatenate([X, other], axis=1), 'weak-perspective', np.full(65, 0.1))
    err = rotation_angle_deg(Rw[-1].T @ truth)
    mir = rotation_angle_deg((D @ Rw[-1] @ D).T @ truth)
    assert min(err, mir) < 1.0, (err, mir)
    assert tr.shape == (30, 3) and np.all(np.isfinite(tr))
    # A translating box: no rotation to tell.
    still = project(np.tile(R[:1], (30, 1, 1)), P, t, noise=0.1)
    assert window_motion(still, 'weak-perspective', np.full(60, 0.1))[0] is None
    with pytest.raises(ValueError, match='camera_model'):
        window_motion(X, 'pinhole')


def test_window_motion_solves_a_plane_under_weak_perspective_as_orthographic():
    rng = np.random.default_rng(4)
    R = true_rotations(30, seed=4)
    P = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), np.zeros(50)])
    X = project(R, P, np.zeros((30, 3)), noise=0.05)
    Rw, _ = window_motion(X, 'weak-perspective', np.full(50, 0.05))
    assert Rw is not None
    truth = R[-1] @ R[0].T
    err = min(rotation_angle_deg(Rw[-1].T @ truth), rotation_angle_deg((D @ Rw[-1] @ D).T @ truth))
    assert err < 3.0, err


def test_a_plane_with_one_foreign_track_is_still_posed_as_a_plane():
    # The transparent scene's plane: a labelling 99 % right leaves it a track of another body.
    # That track alone lifts W* to rank 3, and the general fit gave the plane a depth and a
    # turn of its own (tens of degrees off); posed without it, the plane is a plane again.
    rng = np.random.default_rng(5)
    R = true_rotations(30, seed=5)
    P = np.column_stack([rng.uniform(-0.5, 0.5, (24, 2)), np.zeros(24)])
    X = project(R, P, np.zeros((30, 3)), noise=0.5, seed=5)
    other = project(true_rotations(30, seed=11), rng.uniform(-0.3, 0.3, (1, 3)), np.zeros((30, 3)),
                    noise=0.5, seed=6)
    sigma = np.full(25, 0.5)
    Rw, _, motion = window_motion(np.concatenate([X, other], axis=1), 'orthographic', sigma,
                                  return_motion=True)
    assert motion.degenerate == 'planar'
    assert np.isnan(motion.shape[:, -1]).all() and np.isfinite(motion.shape[:, :-1]).all()
    truth = R[-1] @ R[0].T
    err = min(rotation_angle_deg(Rw[-1].T @ truth), rotation_angle_deg((D @ Rw[-1] @ D).T @ truth))
    assert err < 3.0, err
    # A body's depth spreads over its tracks: a box is not taken for a plane with outliers.
    box = project(R, rng.uniform(-0.5, 0.5, (25, 3)), np.zeros((30, 3)), noise=0.5, seed=7)
    assert window_motion(box, 'orthographic', sigma, return_motion=True)[2].degenerate == 'general'


def test_newest_pose_from_the_cached_shape_continues_the_chain():
    """Per-frame poses from a window's shape (pose_tracking.newest_pose) match the truth like window fits."""
    rng = np.random.default_rng(5)
    R = true_rotations(45, seed=5)
    P = rng.uniform(-0.5, 0.5, (80, 3))
    t = np.cumsum(rng.normal(scale=0.005, size=(45, 3)), axis=0)
    X = project(R, P, t, noise=0.1, seed=5)
    ids = np.arange(100, 180)
    chains = RotationChains()
    Rw, tw, motion = window_motion(X[:30], 'weak-perspective', np.full(80, 0.1), return_motion=True)
    # Earlier publications in another gauge and the other depth mirror: the model must follow them.
    G0 = Rotation.random(random_state=1).as_matrix()
    for f in range(29):
        chains.record(1, f, D @ Rw[f] @ D @ G0)
    R_pub = chains.update(1, np.arange(30), Rw)
    assert chains.last_window[1] and rotation_angle_deg(R_pub.T @ D @ Rw[-1] @ D @ G0) < 1e-6
    model = shape_model(ids, motion, R_pub, chains.last_window, np.full(80, 0.1))
    assert model is not None and model.ids.tolist() == ids.tolist()
    # The model reproduces the window's newest image: R_pub S_pub = the window's own rows.
    pose = newest_pose(model, ids, X[29, :, 0], X[29, :, 1])
    assert rotation_angle_deg(pose[0].T @ R_pub) < 0.05 and pose[2] < 0.2 and pose[3] == 80
    np.testing.assert_allclose(pose[1], tw[-1], atol=1e-3)
    # Later frames: features shuffled and a third of them lost, five mislabelled ones added.
    other = project(true_rotations(45, seed=8), rng.uniform(-0.3, 0.3, (5, 3)), t, noise=0.1, seed=6)
    for f in range(30, 45):
        keep = rng.permutation(80)[:55]
        u = np.concatenate([X[f, keep, 0], other[f, :, 0]])
        v = np.concatenate([X[f, keep, 1], other[f, :, 1]])
        R_f, t_f, rms, n = newest_pose(model, np.concatenate([ids[keep], ids[:5]]), u, v)
        assert n == 60 and rms < 0.2                      # the five intruders rejected
        rel_est, rel_true = R_f @ R_pub.T, R[f] @ R[29].T
        err = min(rotation_angle_deg(rel_est.T @ rel_true), rotation_angle_deg((D @ rel_est @ D).T @ rel_true))
        assert err < 0.5, (f, err)
        assert np.all(np.isfinite(t_f)) and 0.8 < t_f[2] < 1.25
    # Too few of its features left: no pose (the caller refits the window).
    assert newest_pose(model, ids[:5], X[44, :5, 0], X[44, :5, 1]) is None


def test_shape_model_only_for_general_bodies_and_record_keeps_history_bounded():
    rng = np.random.default_rng(4)
    R = true_rotations(30, seed=4)
    P = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), np.zeros(50)])
    chains = RotationChains(history=3)
    Rw, _, motion = window_motion(project(R, P, np.zeros((30, 3)), noise=0.05), 'weak-perspective',
                                  np.full(50, 0.05), return_motion=True)
    R_pub = chains.update(2, np.arange(30), Rw)
    assert motion.degenerate == 'planar' and chains.last_window is not None
    assert shape_model(np.arange(50), motion, R_pub, chains.last_window) is None
    assert shape_model(np.arange(50), motion, R_pub, None) is None
    for stamp in range(30, 35):
        chains.record(2, stamp, np.eye(3))
    stamps, rots = chains.published(2)
    assert stamps.tolist() == [32, 33, 34] and np.allclose(rots, np.eye(3))
    chains.update(2, np.arange(31, 36), None)
    assert chains.last_window is None


def test_one_face_of_a_cached_shape_is_posed_from_the_last_rotation():
    """Once only one face of a box is in view, its points are flat: the frame's rows are fixed on
    that plane only. From the last published rotation, with orthonormal rows at the last scale,
    the cached 3-D shape still poses them (newest_pose(..., prior=R))."""
    rng = np.random.default_rng(7)
    R = true_rotations(60, seed=7)
    P = rng.uniform(-0.5, 0.5, (90, 3))
    P[:30, 2] = 0.5                                    # the face that stays in view
    t = np.cumsum(rng.normal(scale=0.003, size=(60, 3)), axis=0)
    X = project(R, P, t, noise=0.3, seed=7)
    ids = np.arange(90)
    chains = RotationChains()
    Rw, _, motion = window_motion(X[:30], 'weak-perspective', np.full(90, 0.3), return_motion=True)
    R_pub = chains.update(1, np.arange(30), Rw)
    model = shape_model(ids, motion, R_pub, chains.last_window, np.full(90, 0.3))
    assert newest_pose(model, ids, X[29, :, 0], X[29, :, 1]) is not None and model.scale > 0
    prior, free = R_pub, []
    for f in range(30, 60):
        R_f, _, rms, n = newest_pose(model, ids[:30], X[f, :30, 0], X[f, :30, 1], prior=prior)
        rel_true = R[f] @ R[29].T
        err = min(rotation_angle_deg((R_f @ R_pub.T).T @ rel_true),
                  rotation_angle_deg((D @ R_f @ R_pub.T @ D).T @ rel_true))
        assert n == 30 and rms < 0.5 and err < 1.0, (f, rms, err)
        prior = R_f
        # Without the prior the face's rows off its plane come from noise alone.
        loose = newest_pose(dataclasses.replace(model), ids[:30], X[f, :30, 0], X[f, :30, 1])
        if loose is not None:
            rel = loose[0] @ R_pub.T
            free.append(min(rotation_angle_deg(rel.T @ rel_true), rotation_angle_deg((D @ rel @ D).T @ rel_true)))
    assert not free or np.median(free) > 3.0, np.median(free)


def test_a_plane_window_on_the_other_tilt_branch_is_set_aside_for_a_while():
    # Each frame of a plane has two tilt branches under an affine camera (R and D R D); a
    # window fit that took the other branch over its last frames would make the published
    # rotation jump. It is set aside (the last rotation holds), but not forever: after
    # _PLANE_HOLD_FRAMES such frames in a row the chain follows the fits.
    from ms_ros.core.online import _PLANE_HOLD_FRAMES, OnlineSegmenter
    D = np.diag([1.0, 1.0, -1.0])
    tilt = Rotation.from_rotvec([0.15, -0.1, 0.0]).as_matrix()
    R = np.stack([Rotation.from_rotvec([0.0, 0.005 * f, 0.003 * f]).as_matrix() @ tilt for f in range(40)])
    seg = OnlineSegmenter(compute_poses=True)
    stamps = np.arange(40) * 33_333_333
    for f in range(30):
        seg.pose_chains.record(7, stamps[f], R[f])
    window = np.arange(10, 31)
    assert not seg._holds_plane_branch(7, stamps[window], R[window])          # the same branch
    flipped = R[window].copy()
    flipped[-8:] = D @ flipped[-8:] @ D                                     # the other branch at the end
    held = [seg._holds_plane_branch(7, stamps[window], flipped) for _ in range(_PLANE_HOLD_FRAMES + 1)]
    assert held == [True] * _PLANE_HOLD_FRAMES + [False]
    assert not seg._holds_plane_branch(7, stamps[window], R[window])


def test_a_window_fit_that_would_jump_the_rotation_is_set_aside_for_a_while():
    # A fit of the few tracks left of a hiding object can be far off: chained on, the published
    # rotation would turn 13 deg in a frame where the object turns 0.3. It is set aside (the last
    # rotation holds), for at most _PLANE_HOLD_FRAMES frames in a row; a fit that turns the
    # object as fast as it has been turning is not.
    from ms_ros.core.online import _PLANE_HOLD_FRAMES, _POSE_JUMP_DEG, OnlineSegmenter
    R = np.stack([Rotation.from_rotvec([0.0, 0.005 * f, 0.003 * f]).as_matrix() for f in range(40)])
    seg = OnlineSegmenter(compute_poses=True)
    stamps = np.arange(40) * 33_333_333
    for f in range(30):
        seg.pose_chains.record(7, stamps[f], R[f])
    window = np.arange(22, 31)
    assert not seg._jumps(7, stamps[window], R[window])                      # on track
    off = R[window].copy()
    off[-1] = Rotation.from_rotvec([0.23, 0.0, 0.0]).as_matrix() @ off[-1]   # 13 deg off
    held = [seg._jumps(7, stamps[window], off) for _ in range(_PLANE_HOLD_FRAMES + 1)]
    assert held == [True] * _PLANE_HOLD_FRAMES + [False]
    # An agile object (turning 8 deg a frame) may turn as much in the next frame.
    fast = np.stack([Rotation.from_rotvec([0.14 * f, 0.0, 0.0]).as_matrix() for f in range(40)])
    for f in range(30):
        seg.pose_chains.record(8, stamps[f], fast[f])
    assert 0.14 * 180 / np.pi > _POSE_JUMP_DEG
    assert not seg._jumps(8, stamps[window], fast[window])
    # Nor is a fit whose frames do not follow the last published one (nothing to compare).
    assert not seg._jumps(7, stamps[window + 2], off)


def test_a_frame_that_fixes_no_rotation_turns_the_object_on_at_its_recent_rate():
    # Too few tracks, or a fit set aside: the object keeps turning at its rate over the last
    # EXTRAPOLATION_FRAMES published frames (extrapolate); a window the rank test calls
    # translational (plain R_w None) holds the last rotation.
    R = np.stack([Rotation.from_rotvec([0.0, 0.008 * f, 0.004 * f]).as_matrix() for f in range(40)])
    stamps = np.arange(40) * 33_333_333
    chains, held = RotationChains(history=30), RotationChains(history=30)
    for f in range(30):
        chains.record(3, stamps[f], R[f])
        held.record(3, stamps[f], R[f])
    on = np.stack([chains.update(3, stamps[f:f + 1], None, extrapolate=True) for f in range(30, 40)])
    still = np.stack([held.update(3, stamps[f:f + 1], None) for f in range(30, 40)])
    assert rotation_angle_deg(np.swapaxes(on, -1, -2) @ R[30:]).max() < 1e-6
    assert rotation_angle_deg(np.swapaxes(still, -1, -2) @ R[30:]).max() > 4.0
    # Fewer published frames than EXTRAPOLATION_FRAMES: nothing to take a rate from, it holds.
    young = RotationChains(history=30)
    young.record(4, stamps[0], R[0])
    np.testing.assert_allclose(young.update(4, stamps[1:2], None, extrapolate=True), R[0])


def test_the_acceleration_level_of_a_rotation_history():
    from ms_ros.core.pose_tracking import acceleration_level
    period = 33_333_333
    stamps = np.arange(40) * period
    axis = np.array([0.6, 0.0, 0.8])
    # A steady turn accelerates not at all, whatever its rate.
    steady = Rotation.from_rotvec(np.outer(0.01 * np.arange(40), axis)).as_matrix()
    assert acceleration_level(stamps, steady, period) < 1e-9
    # A wobble A sin(2 pi f / P): rates over L frames differenced L apart give its second
    # difference, of RMS A 4 sin^2(pi L / P) / L^2 / sqrt(2) (here 5.0e-3 rad/frame^2).
    A, P, L = 0.3, 36.0, 10
    wobble = Rotation.from_rotvec(np.outer(A * np.sin(2 * np.pi * np.arange(40) / P), axis)).as_matrix()
    expected = A * 4 * np.sin(np.pi * L / P) ** 2 / L ** 2 / np.sqrt(2)
    assert acceleration_level(stamps, wobble, period) == pytest.approx(expected, rel=0.25)
    # A dropped frame changes little; a history shorter than 2 x 3 frames tells nothing.
    keep = np.arange(40) != 17
    assert acceleration_level(stamps[keep], steady[keep], period) < 1e-9
    assert acceleration_level(stamps[:6], steady[:6], period) is None
    # Chain noise of 0.3 deg a frame stays well below a wobble's level.
    rng = np.random.default_rng(0)
    noisy = Rotation.from_rotvec(rng.normal(scale=np.radians(0.3), size=(40, 3))).as_matrix() @ steady
    assert acceleration_level(stamps, noisy, period) < 5e-4
