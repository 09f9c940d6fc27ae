"""The adjustment of a hiding object's frames with its known shape's points held fixed."""
import numpy as np
import threadpoolctl
from scipy.spatial.transform import Rotation

from ms_ros.core.anchored_adjustment import adjust, adjust_kept_frames
from ms_ros.core.pose_tracking import RotationChains, frame_projection, newest_pose, shape_model, window_motion
from ms_ros.core.replay_scoring import relative_rotation_error_deg
from test_pose_tracking import project

threadpoolctl.threadpool_limits(1)


def turning(n, rate=0.01, seed=0, axis=None):
    """Rotations turning steadily about an axis (random if None) with a slow wobble, from a random start."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3) if axis is None else np.asarray(axis, float)
    wobble = rng.normal(scale=0.1, size=3)
    f = np.arange(n)[:, None]
    R0 = Rotation.random(random_state=seed).as_matrix()
    return Rotation.from_rotvec(rate * f * axis / np.linalg.norm(axis) + wobble * np.sin(f / 40.0)).as_matrix() @ R0


def test_fixed_points_stay_and_the_frames_come_back_from_a_perturbed_start():
    rng = np.random.default_rng(1)
    R = turning(12, rate=0.02, seed=1)
    P = rng.uniform(-0.5, 0.5, (40, 3))
    x = project(R, P, np.zeros((12, 3)), noise=0.2, seed=1)
    fr, pi = np.nonzero(np.ones((12, 40), bool))
    fixed = np.arange(40) < 15
    X0 = P.copy()
    X0[~fixed] += rng.normal(scale=0.05, size=(25, 3))
    R0 = Rotation.from_rotvec(rng.normal(scale=0.03, size=(12, 3))).as_matrix() @ R
    c0 = np.full((12, 2), 320.0) + rng.normal(scale=2.0, size=(12, 2))
    Ra, s, c, X, rms = adjust(R0, np.full(12, 190.0), c0, X0, fr, pi, x[fr, pi], fixed=fixed, sigma=0.2,
                              iterations=20)
    assert np.array_equal(X[fixed], P[fixed])
    err = [relative_rotation_error_deg(np.eye(3), Ra[k] @ R[k].T, np.eye(3), np.eye(3)) for k in range(12)]
    assert max(err) < 0.3, err
    assert np.abs(s - 200.0).max() < 1.0 and rms < 0.3
    assert np.abs(X[~fixed] - P[~fixed]).max() < 0.02


def _kept_model(R, x, old, sigma=0.3):
    """A ShapeModel of the points `old` from a window fit over the first 30 frames."""
    chains = RotationChains()
    Rw, _, motion = window_motion(x[:30, old], 'weak-perspective', np.full(old.size, sigma), return_motion=True)
    R_pub = chains.update(1, np.arange(30), Rw)
    model = shape_model(old, motion, R_pub, chains.last_window, np.full(old.size, sigma))
    model.kept = True
    newest_pose(model, old, x[29, old, 0], x[29, old, 1])      # (its scale)
    return model, R_pub


def _pose_while_hidden(R, x, model, R_pub, visible, adjusted, F=30):
    """Pose frames 30.. from the kept model as OnlineSegmenter does; each frame's 30-frame error."""
    prior, errors, published = R_pub, [], {29: R_pub}
    for f in range(30, R.shape[0]):
        ids = np.flatnonzero(visible[f])
        inc = newest_pose(model, ids, x[f, ids, 0], x[f, ids, 1], min_points=6, prior=prior)
        prior = inc[0]
        if adjusted:
            _, c = frame_projection(model, inc[0], ids, x[f, ids, 0], x[f, ids, 1])
            model.frames.append((f, inc[0], model.scale, c))
            del model.frames[:-F]
            use = np.union1d(model.ids, ids)
            frames = [k[0] for k in model.frames]
            tracks = np.where(visible[frames][:, use, None], x[frames][:, use], np.nan)
            out = adjust_kept_frames(model, use, tracks, accel_std=0.002)
            if out is not None:
                prior, model.scale = out[0], out[1]
        published[f] = prior
        if f - 30 in published:
            errors.append(relative_rotation_error_deg(published[f - 30], prior, R[f - 30], R[f]))
    return np.array(errors)


def test_new_tracks_join_a_kept_shape_and_the_pose_follows_the_truth_once_its_own_points_are_gone():
    """The box's own points go out of view one by one over frames 30-60 while new ones come
    into it; from frame 60 only the new points are seen. Adjusted, the new points join the
    shape about where they truly are and the 30-frame errors stay small."""
    rng = np.random.default_rng(4)
    n = 90
    R = turning(n, rate=0.006, seed=4, axis=(0.8, 0.6, 0.0))    # out of the image plane
    P = rng.uniform(-0.5, 0.5, (100, 3))
    t = np.cumsum(rng.normal(scale=0.002, size=(n, 3)), axis=0)
    x = project(R, P, t, noise=0.3, seed=4)
    old, new = np.arange(60), np.arange(60, 100)
    visible = np.zeros((n, 100), bool)
    visible[:30, old] = True
    gone_at = 30 + rng.permutation(60) // 2              # two old points hide per frame
    visible[:, old] = np.arange(n)[:, None] < gone_at[None, :]
    visible[:30, old] = True
    visible[30:, new] = True
    visible[30:40, new[:8]] = False                      # eight come late
    model, R_pub = _kept_model(R, x, old)
    errors = _pose_while_hidden(R, x, model, R_pub, visible, adjusted=True)
    assert np.isin(new, model.ids).all()
    assert np.median(errors) < 2.0 and errors.max() < 2.5, errors
    # The new points where they truly are, in the model's frame (a similarity from the old points).
    S_old, S_new = model.shape[:, np.isin(model.ids, old)], model.shape[:, np.isin(model.ids, new)]
    mo, mp = S_old.mean(axis=1, keepdims=True), P[old].T.mean(axis=1, keepdims=True)
    U, d, Vt = np.linalg.svd((S_old - mo) @ (P[old].T - mp).T)
    Q, scale = U @ Vt, d.sum() / np.sum((P[old].T - mp) ** 2)
    placed = lambda S: (Q.T @ (S - mo)) / scale + mp    # noqa: E731
    rms_new = np.sqrt(np.mean((placed(S_new) - P[new].T) ** 2))
    rms_old = np.sqrt(np.mean((placed(S_old) - P[old].T) ** 2))
    # Within twice the error of the window fit's own points (a 1 x 1 x 1 box), from its shape.
    assert rms_new < 2.0 * rms_old and rms_new < 0.05


def test_a_steady_turn_has_no_acceleration_across_a_dropped_frame():
    from ms_ros.core.anchored_adjustment import _accelerations
    R = Rotation.from_rotvec(np.arange(6)[:, None] * [0.0, 0.02, 0.0]).as_matrix()
    kept = [0, 1, 3, 4, 5]                                # frame 2 dropped
    assert np.abs(_accelerations(R[kept], np.array([1.0, 2.0, 1.0, 1.0]))).max() < 1e-9
    # Taken as consecutive, the gap reads as a jerk of the turn rate.
    assert np.abs(_accelerations(R[kept], np.ones(4))).max() > 0.01
