"""OnlineSegmenter on synthetic rigid bodies: labels every frame, stable ids, poses; the scene generator lives here."""
from dataclasses import dataclass

import numpy as np
import pytest
import threadpoolctl
from scipy.spatial.transform import Rotation

from ms_ros.core.metrics import misclassification
from ms_ros.core.online import OnlineSegmenter, _split_gains

# Multithreaded BLAS on small matrices is ten times slower on a busy machine.
threadpoolctl.threadpool_limits(1)


@dataclass
class Scene:
    """Per frame: feature ids, u, v (pixels), the true object of each feature, and the stamp (ns)."""

    ids: list
    u: list
    v: list
    truth: list
    stamps: list
    rotations: list = None    # per frame (K, 3, 3): true rotation of every body, camera frame


def make_scene(n_frames=300, seed=0, points=(150, 100, 80), enter=(0, 0, 100), leave=(None, None, 230),
               churn=0.01, noise=0.5, scale=200.0, flat=(), spread=0.6, turn=(0.01, 0.02), wobble=(0.2, 0.4)):
    """Rigid bodies seen by a scaled-orthographic camera, features dying and being replaced.

    Object k exists from frame enter[k] to leave[k]; each frame a fraction `churn` (or
    churn[k]) of its features dies and as many new ones (new ids) are born on the same body. Bodies in `flat`
    are planes (local z = 0); bodies start within +-spread of the image centre (scaled). Each
    turns at a rate drawn from `turn` (rad a frame) about one axis plus a wobble of an
    amplitude drawn from `wobble` (rad) about another.
    """
    rng = np.random.default_rng(seed)
    K = len(points)
    centre = np.array([320.0, 240.0])
    # Smooth motions at constant velocity span nearly the same subspace over a short window
    # (to first order in time); wobbles of distinct periods make them independent, as real
    # hand-held and moving objects are.
    axes = rng.normal(size=(K, 2, 3))
    axes /= np.linalg.norm(axes, axis=2, keepdims=True)
    omegas = rng.uniform(*turn, K) * rng.choice([-1, 1], K)
    wobble = rng.uniform(*wobble, K)
    periods = rng.permutation(np.linspace(24.0, 48.0, K))
    phases = rng.uniform(0, 2 * np.pi, K)
    start = rng.uniform(-spread, spread, (K, 3)) * [1, 1, 0]
    vel = rng.normal(scale=0.004, size=(K, 3)) * [1, 1, 0]
    sway = rng.normal(scale=0.1, size=(K, 3)) * [1, 1, 0]
    bodies, owner, born = [], [], []
    next_id = 0
    frames_ids, frames_u, frames_v, frames_truth, stamps, frames_R = [], [], [], [], [], []
    alive = {k: np.zeros(0, np.int64) for k in range(K)}
    local = {}     # feature id -> 3-D point in its body's frame
    for f in range(n_frames):
        for k in range(K):
            present = f >= enter[k] and (leave[k] is None or f < leave[k])
            if not present:
                alive[k] = np.zeros(0, np.int64)
                continue
            ids = alive[k]
            if ids.size:
                ids = ids[rng.random(ids.size) >= (churn[k] if np.ndim(churn) else churn)]
            n_new = points[k] - ids.size
            new = np.arange(next_id, next_id + n_new)
            next_id += n_new
            for i, p in zip(new, rng.uniform(-0.5, 0.5, (n_new, 3))):
                local[int(i)] = p * [1, 1, 0] if k in flat else p
            alive[k] = np.concatenate([ids, new])
        f_ids, f_u, f_v, f_t = [], [], [], []
        waves = np.sin(2 * np.pi * f / periods + phases)
        rot = Rotation.from_rotvec(axes[:, 0] * (omegas * f)[:, None]
                                   + axes[:, 1] * (wobble * waves)[:, None]).as_matrix()
        frames_R.append(rot)
        for k in range(K):
            if alive[k].size == 0:
                continue
            R = rot[k]
            t = start[k] + vel[k] * f + sway[k] * np.cos(2 * np.pi * f / periods[k] + phases[k])
            P = np.array([local[int(i)] for i in alive[k]])
            cam = P @ R.T + t
            uv = centre + scale * cam[:, :2] + rng.normal(scale=noise, size=(alive[k].size, 2))
            f_ids.append(alive[k])
            f_u.append(uv[:, 0])
            f_v.append(uv[:, 1])
            f_t.append(np.full(alive[k].size, k))
        order = rng.permutation(sum(a.size for a in f_ids))    # the tracker's order is arbitrary
        frames_ids.append(np.concatenate(f_ids)[order])
        frames_u.append(np.concatenate(f_u)[order])
        frames_v.append(np.concatenate(f_v)[order])
        frames_truth.append(np.concatenate(f_t)[order])
        stamps.append(1_000_000_000 + f * 33_333_333)
    return Scene(frames_ids, frames_u, frames_v, frames_truth, stamps, frames_R)


def id_switches(results):
    """Changes of the stable id held by the majority of each true object's features, frame to frame."""
    last = {}
    switches = 0
    for res, ids, truth in results:
        for k in np.unique(truth):
            labs = res[truth == k]
            labs = labs[labs >= 0]
            if labs.size == 0:
                continue
            major = int(np.bincount(labs).argmax())
            if k in last and last[k] != major:
                switches += 1
            last[k] = major
    return switches


class Oracle:
    """Stand-in segmenter: the true labels, renamed at random on every fit, a few flipped.

    Finds each column's true object through its newest coordinate, so it tests the online
    machinery (window, association, propagation) apart from any real segmenter.
    """

    def __init__(self, truth_by_u, rng, flip=0.0, n_objects=None):
        self.truth_by_u = truth_by_u
        self.rng = rng
        self.flip = flip

    def fit(self, X, sigma=None):
        truth = np.array([self.truth_by_u[u] for u in X[-1, :, 0].astype(np.float32).tolist()])
        perm = self.rng.permutation(truth.max() + 1)
        labels = perm[truth]
        flips = self.rng.random(labels.size) < self.flip
        labels[flips] = self.rng.integers(0, truth.max() + 1, flips.sum())
        self.labels_ = labels
        self.n_objects_ = int(np.unique(labels).size)
        return self


def _truth_by_u(scene):
    """{float32 u coordinate: true object}: what survives a trip through a PointCloud2."""
    return {u: int(t) for us, ts in zip(scene.u, scene.truth)
            for u, t in zip(us.astype(np.float32).tolist(), ts)}


def oracle_factory(scene, flip=0.0, seed=0):
    truth_by_u = _truth_by_u(scene)
    rng = np.random.default_rng(seed)
    return lambda **params: Oracle(truth_by_u, rng, flip, **params)


def run(segmenter, scene):
    """Feed the scene; (results per labelled frame, frames without a result)."""
    results, missing = [], 0
    for f in range(len(scene.ids)):
        out = segmenter.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
        if out is None:
            missing += 1
            continue
        results.append((out, scene.truth[f]))
    return results, missing


def summary(results):
    errors = np.array([misclassification(out.labels, truth) for out, truth in results])
    switches = id_switches([(out.labels, out.ids, truth) for out, truth in results])
    return errors, switches


def test_oracle_stream_labels_every_frame_with_stable_ids():
    scene = make_scene(n_frames=300, seed=1)
    seg = OnlineSegmenter(first_model_fits=1, segmenter_factory=oracle_factory(scene, flip=0.01), run_every=1,
                          min_frames=10, compute_poses=False)
    results, missing = run(seg, scene)
    assert missing == 9                       # frames 0..8: fewer than min_frames in the window
    errors, switches = summary(results)
    assert errors.mean() < 0.03, errors.mean()
    assert switches <= 3                      # <= 1 per 100 frames
    for out, truth in results:
        np.testing.assert_array_equal(np.unique(out.labels[out.labels >= 0]), out.object_ids)
    # The object entering at frame 100 gets a new id, never one handed out before.
    before = set(np.unique(results[100 - 10][0].labels))
    after = results[150][0].labels[results[150][1] == 2]
    assert np.bincount(after[after >= 0]).argmax() not in before


def test_features_between_runs_get_nearest_subspace():
    scene = make_scene(n_frames=120, seed=2, churn=0.03)
    seg = OnlineSegmenter(first_model_fits=1, segmenter_factory=oracle_factory(scene), run_every=10,
                          min_frames=10, compute_poses=False)
    results, _ = run(seg, scene)
    errors, _ = summary(results)
    # Only the first few frames of a new feature's life and its first run can be unassigned.
    assert errors[20:].mean() < 0.05, errors[20:].mean()
    # The bodies in view from the start keep their ids between runs. The one entering at frame
    # 100 fits no subspace until a run takes it in (its young features borrow labels meanwhile);
    # from the first run after that it holds one id of its own.
    known = [(out.labels[truth < 2], out.ids[truth < 2], truth[truth < 2]) for out, truth in results]
    assert id_switches(known) == 0
    entered = [(out.labels[truth == 2], out.ids[truth == 2], truth[truth == 2])
               for out, truth in results if out.stamp >= scene.stamps[100 + 10]]
    assert id_switches(entered) == 0
    first = entered[0][0]
    assert np.bincount(first[first >= 0]).argmax() not in {0, 1}
    not_ran = [out for out, _ in results if not out.stats['ran_segmenter']]
    assert len(not_ran) > 0.8 * len(results)


def _fragment_scene(seed, frames=70, noise=0.3, scale=200.0):
    """Two turning bodies; the second is first seen on one flat face only (30 tracks on its
    z = 0 plane, as the part of an entering box in view), and from frame 15 three tracks a
    frame are born all over it (up to 100)."""
    rng = np.random.default_rng(seed)
    local = {i: rng.uniform(-0.5, 0.5, 3) for i in range(100)}
    local.update({i: rng.uniform(-0.5, 0.5, 3) * [1, 1, 0] for i in range(100, 130)})
    bodies = [np.arange(100), list(range(100, 130))]
    axes = rng.normal(size=(2, 2, 3))
    axes /= np.linalg.norm(axes, axis=2, keepdims=True)
    scene = Scene([], [], [], [], [])
    for f in range(frames):
        if f >= 15 and len(bodies[1]) < 100:
            for _ in range(3):
                local[130 + len(bodies[1]) - 30] = rng.uniform(-0.5, 0.5, 3)
                bodies[1].append(130 + len(bodies[1]) - 30)
        ids, uv, truth = [], [], []
        for k, members in enumerate(bodies):
            members = np.asarray(members)
            R = Rotation.from_rotvec(axes[k, 0] * 0.02 * f + axes[k, 1] * 0.3 * np.sin(f / (6.0 + 3 * k))).as_matrix()
            t = np.array([[-0.5, 0.0, 0.0], [0.5, 0.1, 0.0]][k]) + 0.3 * np.array(
                [np.sin(f / (9 + 4 * k) + k), np.cos(f / (11 - 3 * k) + 2 * k), 0.0])
            cam = np.array([local[int(i)] for i in members]) @ R.T + t
            ids.append(members)
            uv.append([320.0, 240.0] + scale * cam[:, :2] + rng.normal(scale=noise, size=(members.size, 2)))
            truth.append(np.full(members.size, k))
        uv = np.concatenate(uv)
        scene.ids.append(np.concatenate(ids))
        scene.u.append(uv[:, 0])
        scene.v.append(uv[:, 1])
        scene.truth.append(np.concatenate(truth))
        scene.stamps.append(1_000_000_000 + f * 33_333_333)
    return scene


@pytest.mark.parametrize('seed', [0, 1])
def test_tracks_an_object_gained_since_its_fit_saw_a_flat_fragment_are_labelled_between_fits(seed):
    # The fit at frame 10 sees the second body's flat face only; its 3-D subspace lacks the
    # depth direction, and the tracks born since (off that face) fit it from frame 8 of their
    # lives only once tested against a subspace fitted on all tracks labelled so far, over
    # their own span. Fits 1 in 100 frames: the labels between them are under test.
    scene = _fragment_scene(seed)
    seg = OnlineSegmenter(first_model_fits=1, segmenter_factory=oracle_factory(scene), run_every=100,
                          min_frames=10, compute_poses=False)
    born, right, wrong, total = {}, 0, 0, 0
    for f in range(len(scene.ids)):
        for i in scene.ids[f].tolist():
            born.setdefault(i, f)
        out = seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
        if out is None or f < 35:
            continue
        truth = scene.truth[f]
        in_model = seg._member_labels(out.ids) >= 0
        assert out.stats['fit_frames'] == 10                  # still the first fit's model
        obj = np.bincount(out.labels[(truth == 1) & in_model]).argmax()
        age = f + 1 - np.array([born[i] for i in out.ids.tolist()])
        new = (truth == 1) & ~in_model & (age >= 8)
        right += np.count_nonzero(out.labels[new] == obj)
        wrong += np.count_nonzero((out.labels[new] >= 0) & (out.labels[new] != obj))
        total += np.count_nonzero(new)
    # (Tested against the fragment's subspace alone: 20-36 % of them; now all but a few.)
    assert right >= 0.75 * total, (right, total)
    assert wrong <= 0.02 * total, (wrong, total)


def test_poses_one_per_object_at_newest_frame():
    scene = make_scene(n_frames=40, seed=3, points=(60, 50), enter=(0, 0), leave=(None, None))
    seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10)
    results, _ = run(seg, scene)
    out, truth = results[-1]
    assert out.object_ids.size == 2
    assert out.rotations.shape == (2, 3, 3) and out.translations.shape == (2, 3)
    np.testing.assert_allclose(out.rotations @ out.rotations.transpose(0, 2, 1), np.tile(np.eye(3), (2, 1, 1)),
                               atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(out.rotations), 1.0, atol=1e-6)
    for k, obj in enumerate(out.object_ids):
        # The pose is fitted on the tracks complete over the window, a subset of those in view.
        centroid = [out.u[out.labels == obj].mean(), out.v[out.labels == obj].mean()]
        np.testing.assert_allclose(out.translations[k, :2], centroid, atol=10.0)
        # Weak perspective: depth as a multiple of the window's mean depth.
        assert 0.9 < out.translations[k, 2] < 1.1


def pose_frames(results, scene):
    """ReplayFrames of an online run, for the replay pose score."""
    from ms_ros.core.replay_scoring import ReplayFrame
    stamp_index = {s: f for f, s in enumerate(scene.stamps)}
    return [ReplayFrame(out.stamp, out.labels, truth, dict(zip(out.object_ids.tolist(), out.rotations)),
                        scene.rotations[stamp_index[out.stamp]]) for out, truth in results]


def test_chained_poses_meet_the_relative_rotation_error_over_the_window():
    # The acceptance of the pose output: median error of each object's 30-frame relative rotation
    # <= 3 degrees, with the tracker-like noise of the scene (0.3 px) and features coming and going.
    from ms_ros.core.replay_scoring import pose_error_summary
    scene = make_scene(n_frames=100, seed=5, points=(80, 60), enter=(0, 0), leave=(None, None),
                       noise=0.3, churn=0.01)
    seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10)
    results, _ = run(seg, scene)
    for out, _ in results:
        assert np.all(np.isfinite(out.rotations)) and np.all(np.isfinite(out.translations))
    frames = pose_frames(results, scene)
    score = pose_error_summary(frames, lag=30)
    assert [o['true'] for o in score['per_object']] == [0, 1]
    for o in score['per_object']:
        assert o['lag'] == 30 and o['n'] == len(results) - 30
        assert o['median'] < 1.0, score['per_object']    # measured 0.12 and 0.17
    # Not the identity: the objects turn by tens of degrees over a window.
    R = np.stack([out.rotations for out, _ in results])
    assert rotation_angle(R[-1] @ np.swapaxes(R[0], -1, -2)).min() > 10
    # Each sliding window's own gauge (rotations relative to its start) would fail the same
    # score. (Over the whole pose history, 90 frames of this 100, most fits start at frame 0.)
    unchained = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10, pose_history=0)
    unchained.pose_chains.update = (
        lambda obj, stamps, R_w, anchor=None, information=None, extrapolate=False, smooth=True:
        np.eye(3) if R_w is None else R_w[-1])
    bad = pose_error_summary(pose_frames(run(unchained, scene)[0], scene), lag=30)
    assert bad['median'] > 10, bad['median']


def rotation_angle(R):
    from ms_ros.core.replay_scoring import rotation_angle_deg
    return rotation_angle_deg(R)


def test_camera_model_is_checked():
    with pytest.raises(ValueError, match='camera_model'):
        OnlineSegmenter(camera_model='pinhole')
    assert OnlineSegmenter().camera_model == 'weak-perspective'


def test_looped_stream_resets_and_bad_frames_are_counted():
    scene = make_scene(n_frames=30, seed=4, points=(40, 40), enter=(0, 0), leave=(None, None))
    seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=5, compute_poses=False)
    run(seg, scene)
    assert seg.window.fill == 30
    assert seg.process(scene.ids[5], scene.u[5], scene.v[5], None, scene.stamps[5]) is None
    assert seg.dropped['reset'] == 1 and seg.window.fill == 1
    ids = scene.ids[6].copy()
    ids[:3] = ids[3]
    u = scene.u[6].copy()
    u[10] = np.nan
    seg.process(ids, u, scene.v[6], None, scene.stamps[6])
    assert seg.dropped['duplicate_id'] == 4 and seg.dropped['nonfinite'] == 1
    seg.process(ids, u, scene.v[6], None, scene.stamps[6])
    assert seg.dropped['duplicate_stamp'] == 1


def test_parameters_are_checked():
    with pytest.raises(ValueError, match='min_frames'):
        OnlineSegmenter(F=10, min_frames=20)
    with pytest.raises(ValueError, match='run_every'):
        OnlineSegmenter(run_every=0)
    with pytest.raises(ValueError, match='order_split_ratio'):
        OnlineSegmenter(order_split_ratio=-1.0)
    with pytest.raises(ValueError, match='coverage'):
        OnlineSegmenter(coverage=1.5)
    # coverage 0 (the default): by camera model, a perspective camera's span shorter.
    assert OnlineSegmenter().coverage == 0.7 and OnlineSegmenter(coverage=0.9).coverage == 0.9
    assert OnlineSegmenter(camera_model='perspective').coverage == 0.8


def test_sim_segments_a_scene_with_objects_entering_and_leaving():
    # Real `sim` segmenter, run every 10 frames; three bodies, one entering at 100 and leaving at 230.
    scene = make_scene(n_frames=300, seed=1, points=(100, 70, 60))
    # Fits every 10 frames from frame 10: the entering object is seen by the fit at 110.
    seg = OnlineSegmenter(first_model_fits=1, method='sim', run_every=10, min_frames=10)
    results, missing = run(seg, scene)
    assert missing == seg.min_frames - 1
    errors, switches = summary(results)
    assert errors.mean() < 0.03, errors.mean()
    assert np.median(errors) < 0.02
    assert switches <= 3, switches            # <= 1 per 100 frames
    # Outside the ~10 frames after the object enters, every frame is nearly right.
    steady = np.r_[0:90, 115:291]
    assert np.percentile(errors[steady], 95) < 0.05
    entered = [out for out, truth in results[115 - 9:220 - 9]]
    assert all(out.object_ids.size == 3 for out in entered)
    out, _ = results[-1]
    assert out.stats['rank'] > 0 and out.object_ids.size == 2 and out.rotations.shape == (2, 3, 3)


def test_an_object_whose_tracks_are_all_young_stays_in_the_fit(monkeypatch):
    # A body whose tracks live ten frames or so (an entering object's, or a moving camera's
    # background): the span that covers 70 % of the features in view leaves out all but a few
    # of them, and the object drops out of the fit. The span also covers half of each
    # object's features, so it stays.
    import ms_ros.core.online as online
    scene = make_scene(n_frames=80, seed=3, points=(150, 120, 90), enter=(0, 0, 0), leave=(None,) * 3,
                       churn=(0.0, 0.0, 0.1))

    def third_body_error():
        seg = OnlineSegmenter(first_model_fits=1, method='sim', min_frames=10, compute_poses=False)
        results, _ = run(seg, scene)
        late = [(out, truth) for out, truth in results if out.stamp >= scene.stamps[40]]
        wrong = [np.mean(out.labels[truth == 2] != np.bincount(
            np.maximum(out.labels[truth == 2], 0)).argmax()) for out, truth in late]
        return float(np.mean(wrong)), min(out.object_ids.size for out, _ in late)

    error, fewest = third_body_error()
    assert error < 0.1 and fewest == 3, (error, fewest)
    monkeypatch.setattr(online, '_OBJECT_COVERAGE', 0.0)
    error, fewest = third_body_error()
    # (Measured: 0.21, and 0.37 before the warm start's count also started from a merge of one
    # more: _order_candidates. It drops out of fits and comes back at once, as an object that
    # left the view a moment ago does, so the count of objects alone no longer shows it.)
    assert error > 0.15, (error, fewest)


@pytest.mark.parametrize('mode', ['thread', 'process'])
def test_background_fit_labels_every_frame_from_the_last_model(mode):
    scene = make_scene(n_frames=60, seed=8, points=(80, 60), enter=(0, 0), leave=(None, None))
    seg = OnlineSegmenter(first_model_fits=1, method='sim', background=mode)
    seg.warm_up()
    try:
        results, flushed = [], 0
        for f in range(60):
            out = seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
            if out is not None:
                results.append((out, scene.truth[f]))
            if f % 10 == 0:
                # A fit in flight here is adopted now: at least one a 10 frames, however busy
                # the machine (a fit still running at the next frame lands in a later one).
                flushed += bool(seg.flush())
        assert len(results) == 60 - seg.min_frames + 1
        errors, switches = summary(results)
        assert errors.mean() < 0.03 and switches == 0
        adopted = flushed + sum(out.stats['ran_segmenter'] for out, _ in results)
        assert 3 <= adopted < len(results)       # fits ran beside the frames, not on every one
    finally:
        seg.close()
    with pytest.raises(ValueError, match='cannot run in a process'):
        OnlineSegmenter(background='process', segmenter_factory=Oracle)


@pytest.mark.parametrize('mode', ['thread', 'process'])
def test_first_fit_starts_in_the_background_before_labels_are_due(mode):
    # No frame should pay for a whole fit in line: the first fit starts once tracks are long
    # enough, and is ready to adopt before the window reaches min_frames.
    scene = make_scene(n_frames=20, seed=8, points=(80, 60), enter=(0, 0), leave=(None, None))
    seg = OnlineSegmenter(first_model_fits=1, method='sim', background=mode)
    seg.warm_up()
    try:
        for f in range(seg.min_frames - 1):
            assert seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f]) is None
        assert seg.flush()                      # a model from the early fit, before any label
        f = seg.min_frames - 1
        out = seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
        assert out is not None and (out.labels >= 0).mean() > 0.9
    finally:
        seg.close()


def _rigid_tracks(rng, depth, focal, frames=20, points=120, sigma=0.5):
    """2F x P measurement matrix (eq. 1) of one rotating, translating box through a pinhole camera."""
    pts = rng.uniform(-1, 1, size=(points, 3))
    uv = []
    for t in range(frames):
        R = Rotation.from_rotvec([0.02 * t, 0.03 * t, 0.01 * t]).as_matrix()
        Xc = pts @ R.T + [0.05 * t, 0.0, depth]
        uv.append(focal * Xc[:, :2] / Xc[:, 2:3])
    uv = np.array(uv) + rng.normal(scale=sigma, size=(frames, points, 2))
    return np.concatenate([uv[..., 0], uv[..., 1]], axis=0)


@pytest.mark.parametrize('depth, low, high', [(1000.0, 0.0, 4.0), (4.0, 30.0, np.inf)])
def test_split_gain_is_noise_for_an_affine_body_and_large_under_perspective(depth, low, high):
    # Far away the affine camera fits the body: splitting it gains what noise gives (about 2 in
    # units of one more subspace fitted to noise); close up (depth 2 box widths) it gains a lot.
    rng = np.random.default_rng(1)
    W = _rigid_tracks(rng, depth, focal=100.0 * depth)
    gain = _split_gains(W, np.zeros(W.shape[1], np.int64), 1)[0] / (4 * W.shape[0] * 0.5 ** 2)
    assert low <= gain <= high, gain
    # Only the groups asked for are split.
    assert _split_gains(W, np.zeros(W.shape[1], np.int64), 1, groups=[])[0] == 0.0


def _young_feature_accuracy(seg, scene, ages=(1, 2), skip=30):
    """{age: (fraction unassigned, fraction right)} of features seen for exactly `age` frames."""
    first, counts = {}, {a: [0, 0, 0] for a in ages}
    for f in range(len(scene.ids)):
        for i in scene.ids[f].tolist():
            first.setdefault(i, f)
        out = seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
        if out is None or f < skip:
            continue
        truth = dict(zip(scene.ids[f].tolist(), scene.truth[f].tolist()))
        # Each output id stands for the true object most of its features lie on.
        owner = {int(lab): np.bincount([truth[i] for i in out.ids[out.labels == lab].tolist()]).argmax()
                 for lab in np.unique(out.labels[out.labels >= 0])}
        for i, lab in zip(out.ids.tolist(), out.labels.tolist()):
            age = f - first[i] + 1
            if age in counts:
                c = counts[age]
                c[0] += 1
                c[1] += lab < 0
                c[2] += lab >= 0 and owner[lab] == truth[i]
    return {a: (u / n, right / n) for a, (n, u, right) in counts.items()}


def test_features_in_their_second_frame_are_labelled_by_how_they_moved():
    # Two intermingled bodies, 5 % of the features replaced every frame: a newborn feature's
    # image neighbours belong to either body; from its second frame its motion tells.
    scene = make_scene(n_frames=80, seed=1, points=(120, 100), enter=(0, 0), leave=(None, None),
                       noise=0.3, churn=0.05, spread=0.0)
    seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10, compute_poses=False)
    acc = _young_feature_accuracy(seg, scene)
    assert acc[2][1] >= 0.95, acc              # measured 0.98
    assert acc[2][1] > acc[1][1] + 0.1, acc    # by position alone: 0.77
    # young_confidence above 1 turns the vote off: those features stay unassigned.
    off = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10, compute_poses=False,
                          young_confidence=1.01)
    assert _young_feature_accuracy(off, scene)[2] == (1.0, 0.0)


def _young_cluster_frame(seed=0, T=8, n=30, young=10):
    """One frame's labelling inputs: bodies A (labelled, left) and B (labelled, right), and beside
    A a cluster of B's points coming into view (out from behind A): `young` tracks seen for 3
    frames and `young` newborn. Returns (seg, labels, cur_run, check, W, cols, bases, X, truth)."""
    from types import SimpleNamespace
    from ms_ros.core.online import _affine_basis
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None, None]

    def body(centre, step, turn, m, size=40.0):
        P = rng.uniform(-size, size, (m, 2))
        c, s = np.cos(turn * t), np.sin(turn * t)
        x = c * P[None, :, :1] - s * P[None, :, 1:]
        y = s * P[None, :, :1] + c * P[None, :, 1:]
        return np.concatenate([x, y], axis=2) + centre + step * t + rng.normal(scale=0.3, size=(T, m, 2))

    A = body([200.0, 240.0], [3.0, 0.0], 0.01, n)
    B = body([440.0, 240.0], [0.0, -3.0], -0.02, n)
    C = body([300.0, 240.0], [0.0, -3.0], -0.02, 2 * young, 15.0)   # B's motion, beside A
    X = np.concatenate([A, B, C], axis=1)
    N = X.shape[1]
    cur_run = np.full(N, T)
    cur_run[2 * n:2 * n + young] = 3
    cur_run[2 * n + young:] = 1
    X[:T - 3, 2 * n:2 * n + young] = np.nan
    X[:T - 1, 2 * n + young:] = np.nan
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    labels = np.concatenate([np.zeros(n, np.int64), np.ones(n, np.int64), np.full(2 * young, -1)])
    cols = np.arange(N)
    bases = {o: (*_affine_basis(W[:, cols[labels == o]], 3, 0.5), cols[labels == o]) for o in (0, 1)}
    check = SimpleNamespace(ids=np.arange(N), u=X[-1, :, 0], v=X[-1, :, 1])
    truth = np.concatenate([labels[:2 * n], np.ones(2 * young, np.int64)])
    return OnlineSegmenter(min_assign_frames=6), labels, cur_run, check, W, cols, bases, X, truth


def test_young_tracks_coming_into_view_beside_another_object_take_their_own_objects_label():
    # Out from behind A, B's new tracks lie among A's: their neighbours vote A. The ones seen
    # for 3 frames move as B (A's subspace and velocity gate reject them, and the vote is
    # taken among the objects that pass); the newborn ones then have those for neighbours.
    # (Occlusion feature bag seed 41, far box coming back: wrong newborn labels 42 -> 28.)
    seg, labels, cur_run, check, W, cols, bases, X, truth = _young_cluster_frame()
    out = seg._label_young(labels, cur_run, check, W, cols, bases, X)
    young = labels < 0
    np.testing.assert_array_equal(out[young], truth[young])
    np.testing.assert_array_equal(out[~young], labels[~young])


def test_young_tracks_beside_an_object_they_move_unlike_do_not_take_its_label_when_theirs_has_no_subspace():
    # The far box coming back from behind the near one has too few long tracks left for a
    # subspace: the near box's tests still apply to its new tracks (they move unlike it), and
    # the far box passes untested. (Before, one object without a subspace turned off every
    # test, and the neighbours' vote gave them the near box. Occlusion feature tracks at fit
    # lag 3, seeds 69 / 77 / 85 / 156: 2.47 / 2.45 / 2.05 / 3.88 -> 2.11 / 2.24 / 1.78 / 3.78 %.)
    seg, labels, cur_run, check, W, cols, bases, X, truth = _young_cluster_frame()
    del bases[1]
    out = seg._label_young(labels, cur_run, check, W, cols, bases, X)
    young = labels < 0
    np.testing.assert_array_equal(out[young], truth[young])
    np.testing.assert_array_equal(out[~young], labels[~young])


def test_the_velocity_gate_follows_a_turning_body_across_the_image():
    # A body turning in the image plane moves 2 px/frame faster at one edge than the other; a
    # still cluster just beyond that edge moves 3.7 px/frame unlike the edge, but within the
    # spread of the body's velocities about their median (the gate before: all passed).
    from types import SimpleNamespace
    rng = np.random.default_rng(3)
    t = np.arange(4)[:, None, None]
    P = rng.uniform(-100, 100, (150, 2))
    turn = 0.02 * t
    c, s = np.cos(turn), np.sin(turn)
    body = np.concatenate([c * P[None, :, :1] - s * P[None, :, 1:], s * P[None, :, :1] + c * P[None, :, 1:]], axis=2)
    body = body + np.array([300.0, 240.0]) + np.array([4.0, -1.5]) * t
    still = np.array([430.0, 200.0]) + rng.uniform(-20, 20, (20, 2)) + np.array([0.3, 0.3]) * t
    X = np.concatenate([body, still], axis=1) + rng.normal(scale=0.1, size=(4, 170, 2))
    seg = OnlineSegmenter()
    seg.window = SimpleNamespace(sigma=np.full(170, 0.1))
    members = np.arange(100)
    gate = seg._moves_as(X, np.arange(170), [members])[0]
    assert gate[:150].all()                 # the body's own tracks, its far edges too
    assert not gate[150:].any()
    # (The one-velocity gate: the median's 90th-percentile spread would have let them in.)
    v = (X[-1] - X[0]) / 3
    spread = np.percentile(np.linalg.norm(v[members] - np.median(v[members], axis=0), axis=1), 90)
    assert (np.linalg.norm(v[150:] - np.median(v[members], axis=0), axis=1) < 2 * spread + 1).all()


def test_a_plane_is_posed_over_the_longer_pose_history():
    # A plane's tilt is poorly fixed by one 30-frame window (C-K section 8); over the 60 frames
    # of pose_history the 30-frame relative rotation is several times more accurate.
    from ms_ros.core.replay_scoring import pose_error_summary
    errors = {}
    for seed in (1, 2, 3):
        scene = make_scene(n_frames=100, seed=seed, points=(120, 100), enter=(0, 0), leave=(None, None),
                           noise=0.3, churn=0.005, flat=(0,))
        for history in (0, 60):
            seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10,
                                  camera_model='orthographic', pose_history=history)
            score = pose_error_summary(pose_frames(run(seg, scene)[0], scene), lag=30)
            errors[seed, history] = [o['median'] for o in score['per_object']]
    # Measured: plane 2.35 / 0.79 / 3.62 deg over the window alone, 0.18 / 0.49 / 0.14 over 60;
    # since a window fit on the other tilt branch is set aside (_holds_plane_branch), 0.79 /
    # 0.51 / 0.15 over the window alone and 0.17 / 0.62 / 0.13 over 60.
    assert all(errors[s, 60][0] < 1.0 for s in (1, 2, 3)), errors
    assert np.mean([errors[s, 0][0] for s in (1, 2, 3)]) > np.mean([errors[s, 60][0] for s in (1, 2, 3)])
    # The box (rank 3) is not made worse.
    assert all(errors[s, 60][1] < 0.3 for s in (1, 2, 3)), errors


def test_a_slow_body_whose_tracks_come_and_go_is_posed_over_the_whole_pose_history():
    # A few degrees of turn a window leave the window's depth (and so its turn) to noise; the
    # tracks began before the window, not all in one frame: over the pose history (60) their
    # frames fix it (history_fit). Tracks live ~50 frames here (churn 0.02).
    from ms_ros.core.replay_scoring import pose_error_summary
    errors = {}
    for seed in (1, 2, 3):
        scene = make_scene(n_frames=90, seed=seed, points=(120, 100), enter=(0, 0), leave=(None, None),
                           noise=0.5, churn=0.02, turn=(0.003, 0.006), wobble=(0.02, 0.05))
        for history in (True, False):
            seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10,
                                  camera_model='weak-perspective')
            if not history:
                seg._over_history = lambda *args: None
            score = pose_error_summary(pose_frames(run(seg, scene)[0], scene), lag=30)
            errors[seed, history] = [o['median'] for o in score['per_object']]
    # Measured: 0.32 / 0.34, 0.29 / 0.29, 0.28 / 0.27 deg over the history; 1.00 / 1.22,
    # 1.02 / 1.46, 1.19 / 0.74 from the windows alone.
    assert all(e < 0.6 for s in (1, 2, 3) for e in errors[s, True]), errors
    assert (np.mean([errors[s, True] for s in (1, 2, 3)])
            < 0.5 * np.mean([errors[s, False] for s in (1, 2, 3)])), errors


def test_a_flat_window_fit_is_carried_over_the_longest_span_that_stays_flat(monkeypatch):
    # A rod's tracks (one face of a thin box, in images) are rank 2 over 30-60 frames and show
    # the box's thickness over 90, where a general fit of them is off by 15-25 deg (planar-linear
    # images, seed 11: 4.3 deg median with the 90-frame span refused, 1.5 with this). The
    # longer span is cut by a third until its fit is of the window's kind.
    from ms_ros.core import online
    scene = make_scene(n_frames=100, seed=3, points=(120, 100), enter=(0, 0), leave=(None, None),
                       noise=0.3, churn=0.0)
    seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10, pose_history=90)
    run(seg, scene)
    ids = scene.ids[-1][scene.truth[-1] == 1]
    spans = []
    real = online.window_motion

    def flat_up_to_60(X, camera, sigma, return_motion=False):
        R, t, motion = real(X, camera, sigma, return_motion=True)
        spans.append(X.shape[0])
        motion.degenerate = 'planar' if X.shape[0] <= 60 else 'general'
        return R, t, motion
    monkeypatch.setattr(online, 'window_motion', flat_up_to_60)
    out = seg._long_window(ids, ids.size, 30, 'planar', None)
    assert spans == [90, 60] and out is not None and out[3].size == 60, spans
    # A fit that stays of another kind down to the window's span gives none.
    spans.clear()
    assert seg._long_window(ids, ids.size, 30, 'linear', None) is None
    assert spans == [90, 60, 40], spans

def _shrinking(scene, obj, start, frames, last):
    """The scene with object `obj` losing its features one by one from frame `start` over
    `frames` frames down to `last` of them (an object leaving the image), which stay to the end."""
    keep_ids = None
    out = Scene([], [], [], [], scene.stamps, scene.rotations)
    for f in range(len(scene.ids)):
        ids, truth = scene.ids[f], scene.truth[f]
        mask = np.ones(ids.size, bool)
        if f >= start:
            mine = np.sort(ids[truth == obj])
            if keep_ids is None:
                keep_ids = mine
            n = max(last, int(round(keep_ids.size * (1 - (f - start) / frames))))
            mask = (truth != obj) | np.isin(ids, keep_ids[:n])
        for field in ('ids', 'u', 'v', 'truth'):
            getattr(out, field).append(getattr(scene, field)[f][mask])
    return out


def test_the_last_features_of_a_leaving_object_keep_its_id():
    # Object 2 leaves the view feature by feature; its last 3 features stay 30 frames. Too few
    # to be told apart by their subspace, they used to be lumped with a neighbour, then drag a
    # few of its features into a new object.
    scene = _shrinking(make_scene(n_frames=140, seed=2, points=(100, 90, 60), enter=(0, 0, 0), leave=(None, None, None),
                                  churn=0.0), obj=2, start=60, frames=40, last=3)
    seg = OnlineSegmenter(method='sim', run_every=1, min_frames=10, background='off', compute_poses=False,
                          first_model_fits=1)
    results, _ = run(seg, scene)
    before = results[50 - seg.min_frames + 1][0]
    leaving_id = int(np.bincount(before.labels[scene.truth[50] == 2]).argmax())
    ids_before = set(before.object_ids.tolist())
    for out, truth in results[100 - seg.min_frames + 1:]:
        assert np.all(out.labels[truth == 2] == leaving_id), out.labels[truth == 2]
        assert set(out.object_ids.tolist()) <= ids_before, out.object_ids
    errors, switches = summary(results)
    assert switches == 0 and errors.mean() < 0.01, (switches, errors.mean())


def _swept(scene, obj, start, frames, keep):
    """The scene with an occluding edge sweeping over object `obj` from frame `start`: over
    `frames` frames the share of its features in view, those rightmost in the image, falls to
    `keep`, and stays there to the end."""
    out = Scene([], [], [], [], scene.stamps, scene.rotations)
    for f in range(len(scene.ids)):
        mask = np.ones(scene.ids[f].size, bool)
        if f >= start:
            share = max(keep, 1.0 - (1.0 - keep) * (f - start) / frames)
            mine = scene.truth[f] == obj
            edge = np.quantile(scene.u[f][mine], 1.0 - share)
            mask = ~mine | (scene.u[f] >= edge)
        for field in ('ids', 'u', 'v', 'truth'):
            getattr(out, field).append(getattr(scene, field)[f][mask])
    return out


@pytest.mark.parametrize('seed', [4, 5, 7, 8])
def test_an_object_mostly_hidden_keeps_its_pose_from_its_cached_shape(seed):
    # Nine tenths of object 0 are hidden from frame 40 to 60, and the strip in view keeps losing
    # features and gaining new ones. Window fits of the strip alone are short and thin; the shape
    # learnt before it hid (adjusted with the strip's new points, adjust_kept_frames) poses it.
    # Measured medians 0.5 / 0.7 / 0.7 / 0.8 degrees (2.4 / 1.4 / 1.4 / 2.8 with the new points
    # triangulated once from the poses); posed from window fits alone 8.8 / 7.7 / 2.5 / 4.1.
    from ms_ros.core.replay_scoring import pose_error_summary
    scene = _swept(make_scene(n_frames=120, seed=seed, points=(150, 90), enter=(0, 0), leave=(None, None),
                              noise=0.3, churn=0.05), obj=0, start=40, frames=20, keep=0.1)
    seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10)
    results, _ = run(seg, scene)
    for out, _ in results:
        assert np.all(np.isfinite(out.rotations)) and np.all(np.isfinite(out.translations))
    score = pose_error_summary(pose_frames(results, scene), lag=30)
    hidden = score['per_object'][0]
    assert hidden['true'] == 0 and hidden['n'] >= 0.5 * len(results)
    assert hidden['median'] < 3.0, score['per_object']


def test_one_body_left_in_view_is_not_split_when_its_motion_is_degenerate():
    # Over a short window a body that mostly translates moves in a 2-3 dimensional subspace; its
    # shape interaction matrix then shows blocks and the batch fit proposes two objects. With
    # one object among the candidates, the kept count falls to one once the other object left.
    from ms_ros.core.online import _order_candidates
    from ms_ros.core.registry import make_segmenter
    rng = np.random.default_rng(11)
    T, N = 8, 160
    P = rng.uniform(-0.5, 0.5, (N, 3))
    X = np.empty((T, N, 2))
    for f in range(T):
        R = Rotation.from_rotvec([0.0, 0.002 * f, 0.0]).as_matrix()
        X[f] = 320 + 150 * ((P @ R.T)[:, :2] + [0.02 * f, 0.004 * f]) + rng.normal(scale=0.05, size=(N, 2))
    sigma = np.full(N, 0.1)
    fit = make_segmenter('sim').fit(X, sigma=sigma)
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    orders = _order_candidates(fit, W, sigma)
    assert 1 in orders and orders[1][0].tolist() == [0] * N
    seg = OnlineSegmenter()
    seg._order, seg._frames, seg._order_since = 2, 100, 0     # two objects were kept so far
    seg._fit_frame, seg._fits_since_order = 100, 50
    k, strong = seg._window_order(dict(orders), N, T, allow_one=True)[:2]
    assert k == 1
    labels = seg._consistent_order(np.asarray(fit.labels_), orders, np.arange(N), T)
    assert seg.model_order == 1 and np.unique(labels).tolist() == [0]


def _hidden_then_back(scene, obj, start, frames, back):
    """The scene with object `obj` hidden feature by feature from frame `start` over `frames`
    frames down to 3 tracks (ones still alive at frame `back`), all of it in view again from
    frame `back` on, with the features born meanwhile."""
    out = Scene([], [], [], [], scene.stamps, scene.rotations)
    last = np.sort(scene.ids[back][scene.truth[back] == obj])[:3]
    order = None
    for f in range(len(scene.ids)):
        ids, truth = scene.ids[f], scene.truth[f]
        mask = np.ones(ids.size, bool)
        if start <= f < back:
            mine = ids[truth == obj]
            if order is None:
                order = np.concatenate([last, np.setdiff1d(mine, last)])
            n = max(3, int(round(order.size * (1 - (f - start) / frames))))
            mask = (truth != obj) | np.isin(ids, order[:n])
        for field in ('ids', 'u', 'v', 'truth'):
            getattr(out, field).append(getattr(scene, field)[f][mask])
    return out


def test_an_object_back_from_almost_hidden_gets_its_id_back():
    # Object 2 is hidden down to 3 tracks, which keep its id (held), then comes back with new
    # tracks: they form a new object in the fit, which the held tracks show to be object 2.
    scene = _hidden_then_back(make_scene(n_frames=150, seed=2, points=(100, 90, 60), enter=(0, 0, 0),
                                         leave=(None, None, None), churn=0.01),
                              obj=2, start=40, frames=30, back=90)
    seg = OnlineSegmenter(method='sim', run_every=1, min_frames=10, background='off', compute_poses=False,
                          first_model_fits=1)
    results, _ = run(seg, scene)
    first = results[30][0]
    before = int(np.bincount(first.labels[scene.truth[30 + seg.min_frames - 1] == 2]).argmax())
    for out, truth in results[100 - seg.min_frames + 1:]:
        labs = out.labels[truth == 2]
        assert np.mean(labs == before) >= 0.9, (before, np.unique(labs, return_counts=True))
    # (Its first frames back, before the fit sees it, its tracks go with their neighbours.)
    assert max(out.object_ids.max() for out, _ in results) == 2


def _three_turning_bodies(seed, F=12, n=40):
    """(W (2F, 3n), truth) of three bodies turning 0.4 rad about random axes, 0.3 px noise."""
    rng = np.random.default_rng(seed)
    bodies = []
    for _ in range(3):
        S = rng.uniform(-50, 50, (3, n))
        R = Rotation.from_rotvec(np.outer(np.linspace(0, 1, F), rng.normal(size=3) * 0.4)).as_matrix()
        X = np.einsum('fij,jp->fpi', R[:, :2], S) + rng.uniform(100, 500, 2)
        bodies.append(X + rng.normal(scale=0.3, size=X.shape))
    X = np.concatenate(bodies, axis=1)
    return np.concatenate([X[..., 0], X[..., 1]], axis=0), np.repeat([0, 1, 2], n)


def _mean_subspace_distance(W, labels, k, d=3):
    """Mean squared distance of W's columns to their own group's affine d-subspace."""
    from ms_ros.core import subspace
    D = subspace.affine_subspace_distances(W, labels, k, d)
    return float(D[labels, np.arange(labels.size)].mean())


def _hold_off_fit_refinement(monkeypatch):
    """K-subspaces would mend toy poor cuts by itself: only a merge's own refinement runs, so
    that the fit's candidates stay as the fit gave them (standing for cuts of real windows that
    it does not mend). Returns the stack of merges in progress (empty between calls)."""
    from ms_ros.core import online
    real_refined, real_merge, merging = online._refined, online._best_merge, []

    def refined(W, labels, k, d=3, release=True):
        return real_refined(W, labels, k, d, release) if merging else labels

    def best_merge(*args, **kwargs):
        merging.append(True)
        try:
            return real_merge(*args, **kwargs)
        finally:
            merging.pop()
    monkeypatch.setattr(online, '_refined', refined)
    monkeypatch.setattr(online, '_best_merge', best_merge)
    return merging


def test_an_object_split_in_two_by_the_warm_start_competes_merged_for_one_object_fewer(monkeypatch):
    # The warm start narrows sim's rank scan to its own rank per object; the spectral cut for
    # one object fewer can then be poor, and an object split in two by a first short window
    # stays split, its split judged against that poor cut. When two of the warm start's groups
    # merged (and refined) fit at least as well as all of them, that labelling competes for one
    # object fewer. (Moving-camera feature bag seed 5 at 30 Hz: 8.4-8.9 % wrong -> 2.9 %.)
    from ms_ros.core.online import _order_candidates
    W, truth = _three_turning_bodies(3)
    split = np.where(np.arange(120) < 20, 3, truth)                # body 0 in two halves...
    split[80:85] = 3                                               # ...one with 5 of body 2
    poor = np.where(truth == 2, 1, 0)                              # bodies 1 and 2 together,
    poor = np.where(np.arange(120) < 20, 2, poor)                  # body 0 in two

    class Fit:
        candidates_ = {3: (0.5, poor), 4: (0.6, split)}
        residuals_ = {k: _mean_subspace_distance(W, lab, k) for k, (_, lab) in candidates_.items()}

    _hold_off_fit_refinement(monkeypatch)
    cold = _order_candidates(Fit, W, None, 3)
    assert misclassification(cold[3][0], truth) > 0.1                 # the poor cut stays
    warm = _order_candidates(Fit, W, None, 3, warm_k=4)
    assert misclassification(warm[3][0], truth) == 0.0
    assert warm[3][1] <= Fit.residuals_[4]
    # The cut for one object more is the segmenter's, or one that fits better (another start:
    # a group's parts far apart, _apart_split_start), warm or cold.
    for fit in (warm, cold):
        assert fit[4][1] <= Fit.residuals_[4] * (1 + 1e-9)


def test_the_warm_start_count_also_starts_from_two_of_one_more_merged(monkeypatch):
    # K-subspaces stops in the local minimum its start leads to, and the warm start carries
    # that minimum from window to window: the cut for one object more, two of its groups
    # merged and refined, is another start, kept when it fits better (and its silhouette is
    # no lower). Moving-camera feature tracks with fits 1 frame late, seed 61: the 3-object
    # labelling stayed 24 % wrong for 10 frames at 7-11 % above the truth's distance.
    from ms_ros.core.online import _order_candidates
    W, truth = _three_turning_bodies(3)
    stuck = truth.copy()
    stuck[40:50], stuck[80:90] = 2, 1                                # parts of bodies 1, 2 swapped
    split = np.where(np.arange(120) < 20, 3, truth)                  # all apart, body 0 in two

    class Fit:
        candidates_ = {3: (0.5, stuck), 4: (0.6, split)}
        residuals_ = {k: _mean_subspace_distance(W, lab, k) for k, (_, lab) in candidates_.items()}

    _hold_off_fit_refinement(monkeypatch)                            # (stands for a stuck cut)
    warm = _order_candidates(Fit, W, None, 3, warm_k=3)
    assert misclassification(warm[3][0], truth) == 0.0
    # The order is still judged on the fit's own distances (the bars were set on those).
    assert warm[3][1] == Fit.residuals_[3] and warm[3][5] == Fit.residuals_[3]
    np.testing.assert_array_equal(warm[4][0], split)
    # A start that fits worse is not taken: the truth stays.
    class Good:
        candidates_ = {3: (0.5, truth), 4: (0.6, np.where(np.arange(120) < 60, 3, stuck))}
        residuals_ = {k: _mean_subspace_distance(W, lab, k) for k, (_, lab) in candidates_.items()}
    assert misclassification(_order_candidates(Good, W, None, 3, warm_k=3)[3][0], truth) == 0.0


def test_a_poor_cut_for_k_objects_is_replaced_by_two_of_k_plus_one_merged(monkeypatch):
    # Two bodies whose motions are nearly dependent (a static background and a slowly turning
    # box) can stay joined in the spectral cut for k objects, which splits another body
    # instead and so fits hardly better than k - 1, while the cut for k + 1 separates them.
    # Two of the k + 1 groups merged then stand for k objects (moving-camera feature bag seed
    # 9: 5.6 -> 1.2 % wrong; three-bodies seed 6: 12.1 -> 4.5 %). A cut that gains its share
    # is left alone.
    from ms_ros.core.online import _order_candidates
    W, truth = _three_turning_bodies(5)
    joined = np.where(truth == 2, 1, truth)                          # bodies 1 and 2 together
    poor = np.where(np.arange(120) < 20, 2, joined)                  # ...and body 0 in two
    split = np.where(np.arange(120) < 20, 3, truth)                  # all apart, body 0 in two

    merging = _hold_off_fit_refinement(monkeypatch)

    class Fit:
        candidates_ = {2: (0.6, joined), 3: (0.5, poor), 4: (0.6, split)}
        residuals_ = {k: _mean_subspace_distance(W, lab, k) for k, (_, lab) in candidates_.items()}
    assert Fit.residuals_[2] - Fit.residuals_[3] < 0.1 * (Fit.residuals_[3] - Fit.residuals_[4])
    orders = _order_candidates(Fit, W, None, 3)
    assert misclassification(poor, truth) > 0.3
    assert misclassification(orders[3][0], truth) <= 0.01
    assert orders[3][1] < Fit.residuals_[3]
    np.testing.assert_array_equal(orders[4][0], split)
    np.testing.assert_array_equal(orders[2][0], joined)

    class GoodCut:
        candidates_ = {2: (0.6, joined), 3: (0.5, truth), 4: (0.6, split)}
        residuals_ = {k: _mean_subspace_distance(W, lab, k) for k, (_, lab) in candidates_.items()}
    kept = _order_candidates(GoodCut, W, None, 3)
    np.testing.assert_array_equal(kept[3][0], truth)
    assert merging == []


def test_a_split_is_judged_against_the_refined_cut_for_one_object_fewer():
    # The fit's own residual for k objects is that of its spectral cut; when that cut left part
    # of a body in the wrong group and the refinement mended it, the step to k + 1 objects is
    # judged from the mended labels. Else one body split in two gains what the mending did:
    # two-bodies images seed 58's first model split a box on a gain of 26 against a bar of 3
    # (refined, 1), and kept the split 34 frames (7.1 % wrong -> 0.05 %).
    from ms_ros.core.online import _mended_residual, _order_candidates
    W, truth = _three_turning_bodies(7)
    W, truth = W[:, truth < 2], truth[truth < 2]                     # two bodies, 40 tracks each
    poor = np.where(np.arange(80) < 60, 0, 1)                         # half of body 1 with body 0
    halves = np.where(np.arange(80) >= 60, 2, truth)                  # body 1 in two halves

    class Fit:
        candidates_ = {2: (0.5, poor), 3: (0.6, halves)}
        residuals_ = {k: _mean_subspace_distance(W, lab, k) for k, (_, lab) in candidates_.items()}
    orders = _order_candidates(Fit, W, None, 3)
    assert misclassification(orders[2][0], truth) == 0.0
    # The mended distance is kept beside the fit's own, which the other order rules use.
    assert orders[2][1] == Fit.residuals_[2]
    assert orders[2][5] < 0.2 * Fit.residuals_[2]
    k = OnlineSegmenter()._window_order(dict(orders), 80, W.shape[0] // 2)[0]
    assert k == 2
    # A good cut keeps the fit's own residual (the order bars were set on those).
    assert _mended_residual(1.0, W, truth, truth.copy(), 2) == 1.0


def test_a_strong_gain_adds_an_object_despite_the_silhouette_of_three_groups():
    # Three groups have a lower silhouette than two as a rule, and the silhouette check (a
    # drop of order_silhouette_drop) held the first model of three-bodies seed 6 at two
    # objects for four frames (a gain of 30 against the first model's bar of 4.5). A gain four
    # times the bar now adds the object whatever the silhouette; a moderate one still needs it.
    from ms_ros.core.online import _group_residuals
    rng = np.random.default_rng(4)
    T, n = 12, 40
    bodies = []
    for _ in range(3):
        S = rng.uniform(-50, 50, (3, n))
        R = Rotation.from_rotvec(np.outer(np.arange(T), rng.normal(size=3) * 0.01)).as_matrix()
        bodies.append(np.einsum('fij,jp->fpi', R[:, :2], S) + rng.uniform(100, 500, 2)
                      + np.outer(np.arange(T), rng.normal(size=2))[:, None, :])
    X = np.concatenate(bodies, axis=1) + rng.normal(scale=0.3, size=(T, 3 * n, 2))
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    N = 3 * n
    truth = np.repeat([0, 1, 2], n)
    labellings = {1: np.zeros(N, np.int64), 2: np.minimum(truth, 1), 3: truth}

    def orders(sil3, rss3=None):
        out = {}
        for k, lab in labellings.items():
            rss = _mean_subspace_distance(W, lab, k)
            out[k] = (lab, rss, {1: 0.0, 2: 0.86, 3: sil3}[k], _group_residuals(W, lab, k), None)
        if rss3 is not None:
            out[3] = (out[3][0], rss3, out[3][2], out[3][3], None)
        return out

    seg = OnlineSegmenter()                    # the first model: bar = 1.5 order_gain
    strong = orders(0.58)
    k, _, gains, raw, _ = seg._window_order(strong, N, T)
    assert raw[2] >= 4 * 1.5 * seg.order_gain and k == 3
    k_sil_ok = seg._window_order(orders(0.80), N, T)[0]
    assert k_sil_ok == 3
    # A moderate gain (twice the bar) with the silhouette drop is still refused.
    # raw = N (rss_2 - rss_3) / (4 floor), the floor being the best fit's rss (here rss_3).
    g = 2 * 1.5 * seg.order_gain
    rss3 = strong[2][1] * N / (N + 4.0 * g)
    assert rss3 > 2 * T * seg.order_noise_floor ** 2
    k, _, gains, raw, _ = seg._window_order(orders(0.58, rss3), N, T)
    assert abs(raw[2] - 2 * 1.5 * seg.order_gain) < 1e-6 and gains[2] == 0.0 and k == 2
    assert seg._window_order(orders(0.80, rss3), N, T)[0] == 3


def test_a_split_into_two_halves_far_apart_in_the_image_needs_less_gain():
    # Enter-leave's entering and leaving boxes drift alike: their split gains 2-3 over a window
    # (the bar 3), but their tracks lie 45-70 neighbour spacings apart, and over 72 feature
    # runs no split of one body with halves 10 spacings apart gained 2. Such a split needs 2/3
    # of the bar; one whose halves are neighbours still needs all of it.
    from ms_ros.core.online import _APART_BAR, _group_residuals, _split_apartness
    rng = np.random.default_rng(5)
    T, n = 12, 40
    X = np.concatenate([rng.normal(size=(T, n, 2)) * 3.0 + [100.0 + 200.0 * b, 200.0] for b in range(3)], axis=1)
    truth = np.repeat([0, 1, 2], n)
    coarse, fine = np.minimum(truth, 1), truth
    apart = _split_apartness({2: (coarse,), 3: (fine,)}, X[-1])
    assert apart[2] > 10.0
    mixed = rng.permutation(fine)                       # the same sizes, the halves interleaved
    assert _split_apartness({2: (np.minimum(mixed, 1),), 3: (mixed,)}, X[-1])[2] < 3.0
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    N = 3 * n
    seg = OnlineSegmenter()                    # the first model: bar = 1.5 order_gain
    bar = 1.5 * seg.order_gain
    g = 0.5 * (1.0 + _APART_BAR) * bar         # between the apart split's bar and the full one
    out = {}
    for k, lab in {1: np.zeros(N, np.int64), 2: coarse, 3: fine}.items():
        out[k] = (lab, _mean_subspace_distance(W, lab, k), {1: 0.0, 2: 0.9, 3: 0.9}[k], _group_residuals(W, lab, k), None)
    rss3 = out[2][1] * N / (N + 4.0 * g)
    out[3] = (fine, rss3) + out[3][2:]
    k, _, gains, _, _ = seg._window_order(dict(out), N, T)
    assert abs(gains[2] - g) < 1e-6 and k == 2
    assert seg._window_order(dict(out), N, T, apart={2: 50.0})[0] == 3
    assert seg._window_order(dict(out), N, T, apart={2: 5.0})[0] == 2


def test_a_split_into_halves_that_move_apart_needs_less_gain():
    # A still box's tracks fit a moving one's affine subspace over a short window nearly as
    # well as their own: split off, they gain 0.9-1.9 against the bar of 3 (the occlusion far
    # box coming back). Their velocities are far apart, as two halves of one body's are not.
    from ms_ros.core.online import _SPEED_BAR, _group_residuals, _split_speeds
    rng = np.random.default_rng(6)
    T, n = 12, 40
    t = np.arange(T)[:, None, None]
    moving = rng.uniform(-60, 60, (1, n, 2)) + [200.0, 200.0] + np.array([4.0, -1.0]) * t
    still = rng.uniform(-30, 30, (1, n, 2)) + [300.0, 200.0] + 0.0 * t
    X = np.concatenate([moving, still], axis=1) + rng.normal(scale=0.3, size=(T, 2 * n, 2))
    truth = np.repeat([0, 1], n)
    one = np.zeros(2 * n, np.int64)
    assert _split_speeds({1: (one,), 2: (truth,)}, X)[1] > 3.0
    body = X[:, truth == 0]                                 # one body cut in two
    cut = (np.arange(n) < n // 2).astype(np.int64)
    assert _split_speeds({1: (np.zeros(n, np.int64),), 2: (cut,)}, body)[1] < 1.0
    # The order: with every object but one gone (allow_one), a split gaining a third of the bar
    # or more makes two objects when its halves move apart, and not otherwise.
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    N = 2 * n
    seg = OnlineSegmenter()
    seg._order = 1                                  # settled: bar = order_gain
    bar = seg.order_gain
    g = 0.5 * (1.0 + _SPEED_BAR) * bar
    out = {}
    for k, lab in {1: one, 2: truth}.items():
        out[k] = (lab, _mean_subspace_distance(W, lab, k), {1: 0.0, 2: 0.9}[k], _group_residuals(W, lab, k), None)
    out[2] = (truth, out[1][1] * N / (N + 4.0 * g)) + out[2][2:]
    _, _, _, raw, _ = seg._window_order(dict(out), N, T, allow_one=True)
    assert _SPEED_BAR * bar <= raw[1] < bar
    assert seg._window_order(dict(out), N, T, allow_one=True)[0] == 1
    assert seg._window_order(dict(out), N, T, allow_one=True, moving={1: 3.0})[0] == 2
    assert seg._window_order(dict(out), N, T, allow_one=True, moving={1: 1.0})[0] == 1


def _joining_factory(scene, join):
    """Oracle factory whose n-th fit (from 1) joins true bodies 1 and 2 when join(n) holds."""
    truth_by_u = _truth_by_u(scene)
    fits = [0]

    class Joining(Oracle):
        def fit(self, X, sigma=None):
            super().fit(X, sigma)
            fits[0] += 1
            if join(fits[0]):
                truth = np.array([truth_by_u[u] for u in X[-1, :, 0].astype(np.float32).tolist()])
                self.labels_ = np.minimum(truth, 1)
            return self
    return lambda **params: Joining(truth_by_u, np.random.default_rng(0))


def test_labels_wait_for_a_second_fit_that_agrees_on_the_number_of_objects():
    # The first window is the shortest: its fit may join two bodies, and when the next fit
    # splits them the joined group's id stays with one body and the other's features switch.
    # Labels start once two successive fits agree on the count (first_model_fits), so that
    # first model is never published.
    scene = make_scene(n_frames=40, seed=1, enter=(0, 0, 0), leave=(None, None, None))
    outcomes = {}
    for fits in (1, 2):
        seg = OnlineSegmenter(segmenter_factory=_joining_factory(scene, lambda n: n == 1),
                              min_frames=10, compute_poses=False, first_model_fits=fits)
        results, missing = run(seg, scene)
        outcomes[fits] = (missing, summary(results)[1], results[0][0].object_ids.size)
    assert outcomes[1] == (9, 1, 2)            # the joined model published, then a switch
    assert outcomes[2] == (11, 0, 3)           # two fits of three later: no switch
    with pytest.raises(ValueError, match='first_model_fits'):
        OnlineSegmenter(first_model_fits=0)


def test_the_wait_for_a_confirmed_first_model_is_visible_and_bounded():
    # A segmenter whose fits never agree on the count: labels start at most _FIRST_MODEL_WAIT
    # frames late, and until then the segmenter says that it is confirming its first model.
    from ms_ros.core.online import _FIRST_MODEL_WAIT
    scene = make_scene(n_frames=30, seed=2, enter=(0, 0, 0), leave=(None, None, None))
    seg = OnlineSegmenter(segmenter_factory=_joining_factory(scene, lambda n: n % 2 == 1),   # 2, 3, 2, ...
                          min_frames=10, compute_poses=False)
    confirming = []
    first = None
    for f in range(len(scene.ids)):
        out = seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
        confirming.append(seg.confirming_first_model)
        if out is not None and first is None:
            first = f
    assert first == 9 + _FIRST_MODEL_WAIT
    assert confirming[9:first] == [True] * _FIRST_MODEL_WAIT and not any(confirming[first:])


def test_frames_behind_are_posed_without_a_refit_and_keep_the_pose_score(monkeypatch):
    # Every other frame "behind" (more frames waiting): posed from the cached shapes or at
    # the recent rate, no window factorization, and the 30-frame score stays as it was.
    from ms_ros.core import online
    from ms_ros.core.replay_scoring import pose_error_summary
    scene = make_scene(n_frames=80, seed=5, points=(80, 60), enter=(0, 0), leave=(None, None),
                       noise=0.3, churn=0.01)
    fits = []
    real = online.window_motion
    monkeypatch.setattr(online, 'window_motion', lambda *a, **k: fits.append(1) or real(*a, **k))
    scores, light_fits = {}, None
    for every in (0, 2):
        seg = OnlineSegmenter(segmenter_factory=oracle_factory(scene), min_frames=10)
        results = []
        for f in range(80):
            behind = bool(every) and f % every == 1
            n = len(fits)
            out = seg.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f], behind=behind)
            if behind and out is not None:
                assert len(fits) == n and out.stats['light_poses']
                assert np.all(np.isfinite(out.rotations)) and np.all(np.isfinite(out.translations))
                light_fits = True
            if out is not None:
                results.append((out, scene.truth[f]))
        frames = pose_frames(results, scene)
        scores[every] = max(o['median'] for o in pose_error_summary(frames, lag=30)['per_object'])
    assert light_fits
    # measured 0.13 every frame refitted, 0.14 every other one light
    assert scores[2] < 1.0 and scores[2] < scores[0] + 0.3, scores


def test_a_wrong_first_object_count_is_mended_as_soon_with_a_fit_every_third_frame():
    # Moving-camera seed 29: the first fits see two objects of three. In line, the window
    # that shows the third comes within the first model's grace; with a fit every third frame
    # (as a background fit lands in real time on two cores) it must too: 3 frames of two
    # objects, where a grace counted in frames alone kept 9 (8.5 % wrong).
    from ms_ros.synth.frames import feature_frames
    from ms_ros.synth.scenes import build_scene
    scene = build_scene('moving-camera', seed=29)
    seg = OnlineSegmenter(background='off', camera_model=scene.camera.model, run_every=3)
    counts, errors = [], []
    for k, (ids, u, v, sigma, truth) in enumerate(feature_frames(scene, 45)):
        out = seg.process(ids, u, v, sigma, stamp=(k + 1) * 33_333_333)
        if out is not None:
            counts.append(out.stats['n_objects'])
            by_id = dict(zip(ids.tolist(), truth.tolist()))
            errors.append(misclassification(out.labels, np.array([by_id[i] for i in out.ids.tolist()])))
    assert counts[0] == 2 and all(c == 3 for c in counts[3:]), counts       # measured 222333...
    assert np.mean(errors) < 0.05, np.mean(errors)                           # measured 3.96 %


def test_a_split_that_gains_only_what_two_foreign_tracks_cost_adds_no_object():
    # One box: a face (a plane) and the rest. Two neighbouring tracks of another motion (an
    # entering box's first tracks) lie far from the box's subspace; cut off with the face, they
    # take the spare direction of the face's 3-D subspace, and the split gains what they cost.
    # Without them (they bend the face's subspace: subspace.bending_members) it gains nothing.
    from ms_ros.core import subspace
    from ms_ros.core.online import _group_residuals, _robust_drops
    rng = np.random.default_rng(7)
    T, n = 16, 60
    R = Rotation.from_rotvec(np.outer(np.linspace(0, 1, T), [0.2, 0.3, 0.1])).as_matrix()
    face = np.vstack([rng.uniform(-50, 50, (2, n)), np.full((1, n), 40.0)])
    rest = rng.uniform(-50, 50, (3, n))
    box = np.einsum('fij,jp->fpi', R[:, :2], np.hstack([face, rest])) + [300.0, 240.0]
    t = np.arange(T)[:, None, None]
    foreign = np.array([[40.0, 100.0], [42.0, 101.0]])[None] + np.array([3.0, 0.5]) * t + 0.05 * t ** 2
    X = np.concatenate([box, foreign], axis=1) + rng.normal(scale=0.1, size=(T, 2 * n + 2, 2))
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    N = 2 * n + 2
    split = np.r_[np.zeros(n), np.ones(n), np.zeros(2)].astype(np.int64)   # face + foreign, rest
    bent = subspace.bending_members(W, split == 0, 3)
    assert sorted(bent.tolist()) == [2 * n, 2 * n + 1]
    one = np.zeros(N, np.int64)
    out = {}
    for k, lab in {1: one, 2: split}.items():
        out[k] = (lab, _mean_subspace_distance(W, lab, k), {1: 0.0, 2: 0.9}[k], _group_residuals(W, lab, k), None)
    seg = OnlineSegmenter()
    seg._order = 1                                  # settled: bar = order_gain
    raw = seg._window_order(dict(out), N, T, allow_one=True)[3]
    assert raw[1] > 4.0 * seg.order_gain             # the plain gain: strong evidence
    robust = _robust_drops(out, W)
    assert seg._window_order(dict(out), N, T, allow_one=True, robust=robust)[3][1] == 0.0
    assert seg._window_order(dict(out), N, T, allow_one=True, robust=robust)[0] == 1
    # A second body's split keeps its gain: no track of it bends a subspace.
    W2, truth = _three_turning_bodies(8)
    two = np.minimum(truth, 1)
    orders = {2: (two,), 3: (truth,)}
    assert _robust_drops(orders, W2) == {}


def test_three_foreign_tracks_that_share_the_direction_they_bend_are_found():
    # A hidden box's last three tracks among a slowly turning box's 120 (occlusion features
    # 199): moving alike, they share one direction of the group's subspace by thirds (each
    # under the pair rule's reach), and stand out from the box's own tracks.
    from ms_ros.core import subspace
    rng = np.random.default_rng(5)
    T, n = 16, 120
    R = Rotation.from_rotvec(np.outer(np.linspace(0, 1, T), [0.02, 0.05, 0.01])).as_matrix()
    t = np.arange(T)[:, None]
    box = np.einsum('fij,jp->fpi', R[:, :2], rng.uniform(-60, 60, (3, n))) + ([300.0, 240.0] + [2.0, 0.3] * t)[:, None]
    hidden = ([250.0, 200.0] + 6.0 * np.c_[np.sin(t / 3.0), np.cos(t / 4.0)])[:, None] + rng.uniform(-5, 5, (1, 3, 2))
    X = np.concatenate([box, hidden], axis=1) + rng.normal(scale=0.3, size=(T, n + 3, 2))
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    members = np.ones(n + 3, bool)
    h = subspace.subspace_leverage(W, np.flatnonzero(members), 3)
    top = np.sort(h)[::-1]
    assert top[:2].sum() < subspace.PAIR_LEVERAGE < top[:3].sum(), top[:4]
    assert sorted(subspace.bending_members(W, members, 3, most=3).tolist()) == [n, n + 1, n + 2]
    assert subspace.bending_members(W, members, 3, most=2).size == 0     # the pair rule alone


def test_a_split_that_one_gross_track_carries_adds_no_object():
    # One slowly turning box (the near box of occlusion images 193) and one track of another
    # motion among its tracks (the hidden far box's last). Cut off with 12 of the box's tracks,
    # the track fits their group's subspace 20 times better; that group is too small for its
    # bending members to be looked for, and the split gains what the track cost. It carries
    # most of the drop (_carrying_members): without it the split gains nothing.
    from ms_ros.core.online import _group_residuals, _robust_drops
    rng = np.random.default_rng(3)
    T, n = 19, 200
    R = Rotation.from_rotvec(np.outer(np.linspace(0, 1, T), [0.1, 0.3, 0.05])).as_matrix()
    points = rng.uniform(-60, 60, (3, n))
    t = np.arange(T)[:, None]
    box = np.einsum('fij,jp->fpi', R[:, :2], points) + ([300.0, 240.0] + np.array([2.0, 0.3]) * t)[:, None]
    foreign = (np.array([250.0, 200.0]) + 8.0 * np.c_[np.sin(t / 3.0), np.cos(t / 4.0)])[:, None]
    X = np.concatenate([box, foreign], axis=1) + rng.normal(scale=0.1, size=(T, n + 1, 2))
    W = np.concatenate([X[..., 0], X[..., 1]], axis=0)
    N = n + 1
    one = np.zeros(N, np.int64)
    split = np.r_[np.ones(12), np.zeros(n - 12), 1].astype(np.int64)
    out = {}
    for k, lab in {1: one, 2: split}.items():
        out[k] = (lab, _mean_subspace_distance(W, lab, k), {1: 0.0, 2: 0.9}[k], _group_residuals(W, lab, k), None)
    seg = OnlineSegmenter()
    seg._order = 1
    assert seg._window_order(dict(out), N, T, allow_one=True)[3][1] > 4.0 * seg.order_gain
    robust = _robust_drops(out, W)
    assert 1 in robust and robust[1] < 0.05 * (N * (out[1][1] - out[2][1]))
    assert seg._window_order(dict(out), N, T, allow_one=True, robust=robust)[0] == 1
