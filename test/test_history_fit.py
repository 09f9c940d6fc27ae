"""Shape and motion over the pose history with tracks partly missing (history_fit), and the
data-side measure of how well a window fixes depth (pose_tracking.depth_information)."""
import numpy as np
from scipy.spatial.transform import Rotation

from ms_ros.core.history_fit import affine_shape, history_motion, plane_history_motion
from ms_ros.core.pose_tracking import depth_information
from ms_ros.core.replay_scoring import relative_rotation_error_deg as relative_error_deg
from ms_ros.core.shape_motion import metric_upgrade, recover_shape_and_motion


def slow_body(seed, F=60, P=80, rate=0.005, noise=0.5):
    """A body turning `rate` rad a frame (a slow one: 5.7 deg over 20 frames) under weak
    perspective; its tracks start at random frames, all seen over the last 20."""
    rng = np.random.default_rng(seed)
    S = rng.uniform(-1, 1, (3, P)) * 60
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = (Rotation.from_rotvec(np.outer(np.arange(F) * rate, axis)).as_matrix()
         @ Rotation.random(random_state=seed).as_matrix())
    s = 1 + 0.002 * np.arange(F)
    X = (s[:, None, None] * np.einsum('fij,jp->fpi', R[:, :2], S) + np.array([320.0, 240.0])
         + rng.normal(0, noise, (F, P, 2)))
    start = rng.integers(0, 40, P)
    X[np.arange(F)[:, None] < start[None]] = np.nan
    return X, R


def test_the_history_fixes_a_slow_bodys_turn_better_than_its_window():
    window_err, history_err = [], []
    for seed in range(6):
        X, R = slow_body(seed)
        m = recover_shape_and_motion(X[-20:], camera='weak-perspective', sigma=0.5)
        fit, rows = history_motion(X, affine_shape(X[-20:]), 'weak-perspective', sigma=0.5)
        assert rows[-1] == 59 and rows.size >= 55          # the frames that see 6 of its points
        assert fit.residual < 0.55                          # the noise, 0.5 px
        at = {f: i for i, f in enumerate(rows)}
        window_err.append(relative_error_deg(m.rotations[0], m.rotations[-1], R[40], R[59]))
        history_err.append(relative_error_deg(fit.rotations[at[40]], fit.rotations[at[59]], R[40], R[59]))
    # Measured: window 0.2-1.9 deg (mean 1.40), history 0.4-1.0 (mean 0.69).
    assert np.mean(history_err) < 0.7 * np.mean(window_err)


def test_an_upgrade_gone_flat_in_the_first_round_does_not_end_the_fit():
    # Seed 2 with 100 tracks: the first round's metric upgrade clips L's weakest eigenvalue
    # (a flat shape); that round refines the affine shape instead and a later one upgrades.
    X, R = slow_body(2, P=100)
    m = recover_shape_and_motion(X[-20:], camera='weak-perspective', sigma=0.5)
    out = history_motion(X, affine_shape(X[-20:]), 'weak-perspective', sigma=0.5)
    assert out is not None
    fit, rows = out
    at = {f: i for i, f in enumerate(rows)}
    # Measured: 0.69 deg against the window's 3.95.
    assert relative_error_deg(fit.rotations[at[40]], fit.rotations[at[59]], R[40], R[59]) < 1.0
    assert relative_error_deg(m.rotations[0], m.rotations[-1], R[40], R[59]) > 3.0


def test_a_mislabelled_track_is_left_out_of_the_history_fit():
    X, R = slow_body(3)
    # Track 0 jumped onto another body's feature 12 px away at frame 45 (a drift it would take
    # for depth parallax; a jump no point of a rigid body makes).
    X[45:, 0] += [9.0, -8.0]
    fit, _ = history_motion(X, affine_shape(X[-20:]), 'weak-perspective', sigma=0.5)
    assert np.isnan(fit.shape[:, 0]).all()
    assert np.isfinite(fit.shape[:, 1:]).all()
    assert fit.residual < 0.55


def turning_plane(seed, F=90, P=120, noise=0.5):
    """A plane under orthography turning 0.01 rad a frame about a random axis, rocking 0.08 rad
    (transparent's plane); its tracks live 20-45 frames, 12 of them over the last 30."""
    rng = np.random.default_rng(seed)
    S = np.vstack([rng.uniform(-1, 1, (2, P)) * np.array([[140.0], [100.0]]), np.zeros((1, P))])
    t = np.arange(F)
    w, a = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
    turn = np.outer(0.01 * t, w) + np.outer(0.08 * np.sin(2 * np.pi * t / 100 + rng.uniform(0, 6)), a)
    R = (Rotation.from_rotvec(turn).as_matrix()
         @ Rotation.from_rotvec(0.3 * rng.uniform(-1, 1, 3)).as_matrix())
    X = np.einsum('fij,jp->fpi', R[:, :2], S) + np.array([320.0, 240.0]) + rng.normal(0, noise, (F, P, 2))
    start = rng.integers(-30, F - 10, P)
    end = start + rng.integers(20, 45, P)
    start[:12], end[:12] = np.minimum(start[:12], F - 30), F
    X[(t[:, None] < start[None]) | (t[:, None] >= end[None])] = np.nan
    return X, R


def plane_fits(X, sigma=0.5):
    """(window fit of the tracks over the last 30 frames, plane_history_motion of every track
    seen over 10 frames from them, the kept columns)."""
    last = np.isfinite(X[-30:]).all(axis=(0, 2))
    window = recover_shape_and_motion(X[-30:, last], 'orthographic', sigma=sigma)
    kept = np.isfinite(X).all(axis=2).sum(axis=0) >= 10
    base = last[kept]
    complete = np.isfinite(X[:, kept][:, base]).all(axis=(1, 2))
    history = plane_history_motion(X[:, kept], affine_shape(X[complete][:, kept][:, base], rank=2),
                                   base, sigma=sigma)
    return window, history, kept


def test_the_history_fixes_a_planes_turn_better_than_its_window():
    window_err, history_err = [], []
    for seed in range(8):
        X, R = turning_plane(seed)
        window, (fit, rows), _ = plane_fits(X)
        assert window.degenerate == fit.degenerate == 'planar'
        assert rows.size == 90 and fit.residual < 0.55      # every frame; the noise, 0.5 px
        window_err.append(relative_error_deg(window.rotations[0], window.rotations[-1], R[60], R[89]))
        history_err.append(relative_error_deg(fit.rotations[60], fit.rotations[89], R[60], R[89]))
    # Measured: window 0.4-24.4 deg (median 5.5), history 0.3-9.6 (median 0.5; seed 7's plane
    # turns about the optical axis and barely tilts).
    assert np.median(history_err) < 1.0 and np.median(window_err) > 3.0
    assert np.mean(history_err) < 0.5 * np.mean(window_err)


def test_a_foreign_track_is_left_out_of_the_planes_history_fit():
    X, R = turning_plane(3)
    # Track 0 (seen to the end) jumped onto another body's feature at frame 70.
    X[70:, 0] += [9.0, -8.0]
    _, (fit, rows), kept = plane_fits(X)
    assert kept[0] and np.isnan(fit.shape[:, 0]).all()
    assert np.isfinite(fit.shape[:, 1:]).all() and fit.residual < 0.55
    # Measured: 0.43 deg over the last 30 frames, as without the jump.
    assert relative_error_deg(fit.rotations[60], fit.rotations[89], R[60], R[89]) < 1.0


def test_depth_information_grows_with_the_turn_and_is_read_off_the_tracks():
    still, _ = slow_body(1, rate=0.0)
    slow, _ = slow_body(1, rate=0.005)
    fast, _ = slow_body(1, rate=0.02)
    d0, d1, d2 = (depth_information(x[-20:], 0.5) for x in (still, slow, fast))
    assert 3 * d0 < d1 < d2                                   # s_3 is noise alone without a turn
    assert d2 > 10 * d1                                       # ~ the turn squared (16x)
    assert depth_information(slow[:, :3], 0.5) == 0.0        # too few tracks to tell
    assert depth_information(slow, 0.5) == 0.0                # tracks not complete


def test_metric_upgrade_weighs_frames_and_equal_weights_change_nothing():
    X, _ = slow_body(2, rate=0.02)
    C = X[-20:] - X[-20:].mean(axis=1, keepdims=True)
    Wr = np.concatenate([C[:, :, 0], C[:, :, 1]], axis=0)
    U, s, _ = np.linalg.svd(Wr, full_matrices=False)
    M_hat = U[:, :3] * np.sqrt(s[:3])
    for camera in ('orthographic', 'weak-perspective'):
        A = metric_upgrade(M_hat, camera)
        L, L1 = A @ A.T, (lambda B: B @ B.T)(metric_upgrade(M_hat, camera, weights=np.ones(20)))
        np.testing.assert_allclose(L1, L, rtol=1e-9, atol=1e-12 * np.abs(L).max())
    # A frame whose rows are garbage: weighed down, the upgrade stays near the clean one.
    bad = M_hat.copy()
    bad[[5, 25]] *= 3.0
    clean = metric_upgrade(M_hat, 'weak-perspective')
    w = np.ones(20)
    w[5] = 1e-6
    L_clean = clean @ clean.T
    err_w = np.abs((lambda B: B @ B.T)(metric_upgrade(bad, 'weak-perspective', weights=w)) - L_clean).max()
    err_u = np.abs((lambda B: B @ B.T)(metric_upgrade(bad, 'weak-perspective')) - L_clean).max()
    assert err_w < 0.3 * err_u                                # measured 0.18
