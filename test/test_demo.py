"""ms-demo: pictures from a synthetic window (no ROS), per-object scores, bad input, end to end."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.cli import demo, figures
from ms_ros.core.factorization import CosteiraKanadeSegmenter
from ms_ros.core.registry import make_segmenter
from ms_ros.synth.rigid_trajectories import random_rigid_trajectories
from msg_conversions.clouds import LABEL_DTYPE
from msg_conversions.markers import object_colour

try:
    import ms_ros.nodes.segmentation_node  # noqa: F401
    import ms_ros.nodes.tracker_node  # noqa: F401
    HAVE_NODES = True
except ImportError:
    HAVE_NODES = False


def _png(path):
    """(H, W, 3) float RGB of a PNG written by the figures."""
    import matplotlib.image
    assert Path(path).is_file(), path
    return matplotlib.image.imread(str(path))[..., :3]


def _assert_picture(path, min_w=500, min_h=300):
    img = _png(path)
    h, w = img.shape[:2]
    assert w >= min_w and h >= min_h, (path, img.shape)
    # Real content: many distinct colours and not one flat field.
    assert img.std() > 0.05, path
    rgb = (img.reshape(-1, 3) * 255).astype(np.int64)
    assert np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2]).size > 50, path
    return img


def _has_colour(img, rgb, tol=0.04, min_pixels=20):
    return int((np.abs(img - np.asarray(rgb)).max(axis=2) < tol).sum()) >= min_pixels


@pytest.fixture(scope='module')
def window():
    X, truth = random_rigid_trajectories((40, 30), F=20, noise=0.3, seed=3)
    # Tracker order mixes the objects, as a real tracker does.
    perm = np.random.default_rng(1).permutation(truth.size)
    return X[:, perm], truth[perm]


def test_figures_from_a_synthetic_window(window, tmp_path):
    X, truth = window
    sim = make_segmenter('sim').fit(X)
    ck = CosteiraKanadeSegmenter(n_objects=2, sigma=0.3).fit(X)
    assert sim.n_objects_ == 2 and ck.n_objects_ == 2

    p = figures.shape_interaction_figure(tmp_path / 'sim.png', ck.Q_, ck.order_, ck.block_bounds_,
                                         sim.affinity_, sim.labels_, truth=truth)
    img = _assert_picture(p, 900, 300)
    # The truth strips are drawn in the objects' colours.
    assert _has_colour(img, object_colour(0)) and _has_colour(img, object_colour(1))

    p = figures.energy_profile_figure(tmp_path / 'eps.png', ck.energy_profile_, ck.block_bounds_,
                                      ck.rank_, truth_sorted=truth[ck.order_])
    _assert_picture(p)
    p = figures.trajectories_figure(tmp_path / 'tracks.png', X, sim.labels_)
    img = _assert_picture(p)
    assert _has_colour(img, object_colour(0)) and _has_colour(img, object_colour(1))

    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (240, 320), dtype=np.uint8)
    wrong = np.zeros(truth.size, bool)
    wrong[:3] = True
    u, v = X[-1, :, 0] / 2, X[-1, :, 1] / 2
    view = figures.FrameView(image, u, v, sim.labels_, wrong, 'frame 19')
    p = figures.frames_figure(tmp_path / 'frames.png', [view, view, view])
    img = _assert_picture(p)
    assert _has_colour(img, figures.MISMATCH_COLOUR, tol=0.08, min_pixels=10)

    t = np.linspace(0, 1, 20)
    series = {0: (10 * t, 11 * t, '', 'box-a'), 1: (np.zeros(20), None, 'translational')}
    p = figures.rotation_figure(tmp_path / 'rot.png', t, series)
    _assert_picture(p)


def test_frames_figure_needs_a_frame(tmp_path):
    with pytest.raises(ValueError, match='at least one frame'):
        figures.frames_figure(tmp_path / 'x.png', [])


def _synthetic_recording():
    """Two true objects, 12 frames; output ids swap at frame 8; one feature of object 1 is wrong."""
    rec = demo.Recording()
    truth = np.array([0] * 6 + [1] * 4)
    omega = {0: np.array([0.0, 0.03, 0.0]), 1: np.array([0.02, 0.0, 0.01])}
    for f in range(12):
        stamp = 1_000 + f
        rec.frame_stamps.append(stamp)
        pred = np.where(truth == 0, 5, 2)
        pred[6] = 5  # a feature of true object 1 labelled as object 0
        if f >= 8:
            pred = np.where(pred == 5, 2, 5)
        lab = np.zeros(truth.size, LABEL_DTYPE)
        lab['id'] = np.arange(truth.size)
        lab['label'] = pred
        rec.labels[stamp] = lab
        rec.truth[stamp] = truth
        true_R = np.stack([Rotation.from_rotvec(f * omega[k]).as_matrix() for k in (0, 1)])
        rec.true_poses[stamp] = true_R
        # Estimates: exact for true object 0, 2 degrees off about z per frame for object 1.
        skew = Rotation.from_rotvec([0, 0, np.radians(2.0 * f)]).as_matrix()
        id0, id1 = (5, 2) if f < 8 else (2, 5)
        rec.est_poses[stamp] = {id0: true_R[0], id1: skew @ true_R[1]}
    return rec


def test_per_object_scores_break_down_errors_switches_and_rotation():
    rows = demo.per_object_scores(_synthetic_recording(), lag=5)
    assert [r['true'] for r in rows] == [0, 1]
    r0, r1 = rows
    assert r0['features'] == 6 and r1['features'] == 4
    assert r0['misclassification'] == 0.0
    assert r1['misclassification'] == pytest.approx(0.25)
    assert r0['id_switches'] == 1 and r1['id_switches'] == 1
    assert r0['id'] == 5 and r1['id'] == 2   # the ids held longest (8 of 12 frames)
    # Only frames 5-7 pair with frames 0-2 under one output id (later pairs straddle the switch);
    # object 0's poses are exact, object 1's drift 10 degrees in 5 frames.
    assert r0['rotation_error_deg'] == pytest.approx(0.0, abs=1e-6)
    assert r1['rotation_error_deg'] == pytest.approx(10.0, abs=0.5)
    # The same definition as ms-replay's pose score, object by object.
    from ms_ros.core.replay_scoring import ReplayFrame, pose_error_summary
    rec = _synthetic_recording()
    frames = [ReplayFrame(s, rec.labels[s]['label'], rec.truth[s], rec.est_poses[s], rec.true_poses[s])
              for s in sorted(rec.truth)]
    replay_rows = pose_error_summary(frames, lag=5, min_lag=5)['per_object']
    assert [r['rotation_error_deg'] for r in rows] == [r['median'] for r in replay_rows]
    # The default lag is the node's window: 12 frames are too few for it (and for 10).
    assert all(r['rotation_error_deg'] is None for r in demo.per_object_scores(rec))


def test_window_trajectories_keep_tracks_seen_in_every_frame():
    from msg_conversions.clouds import FEATURE_DTYPE
    rec = demo.Recording()
    for f in range(5):
        a = np.zeros(3 if f != 2 else 2, FEATURE_DTYPE)
        a['id'] = [4, 7, 9][:a.size]
        a['u'], a['v'], a['sigma'] = 10.0 * f, 1.0, 0.5
        rec.features[f] = a
    rec.labels[4] = np.zeros(0, LABEL_DTYPE)
    stamps, ids, X, sigma = demo.window_trajectories(rec, F=4)
    assert stamps.tolist() == [1, 2, 3, 4]
    assert ids.tolist() == [4, 7]
    assert X.shape == (4, 2, 2) and np.allclose(X[:, 0, 0], [10, 20, 30, 40])
    assert np.allclose(sigma, 0.5)


def test_missing_bag_is_one_line_and_exit_2(tmp_path, capsys):
    assert demo.main([str(tmp_path / 'nope'), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'nope: bag not found' in err[0] and err[0].startswith('ms-demo: ')


def test_bad_window_is_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        demo.parse_args(['--window', '2'])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().endswith('--window must be at least 3 frames')


@pytest.mark.timeout(180)
@pytest.mark.skipif(not HAVE_NODES, reason='tracker or segmentation node not importable yet')
def test_demo_end_to_end_on_the_bundled_bag(repo_root, tmp_path):
    script = Path(sys.executable).parent / 'ms-demo'
    cmd = [str(script)] if script.exists() else [sys.executable, '-m', 'ms_ros.cli.demo']
    out = tmp_path / 'out'
    proc = subprocess.run(cmd + ['--out', str(out)], cwd=repo_root, capture_output=True, text=True,
                          timeout=170)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout
    assert 'box-a' in text and 'box-b' in text and 'Foxglove' in text and 'AnyReader' in text
    mcap = out / 'two_bodies_replay' / 'two_bodies_replay.mcap'
    assert mcap.is_file() and str(mcap) in text
    for name, _ in demo.PICTURES.values():
        _assert_picture(out / name)
        assert name in text
    # The table: one row per true object, errors in percent; the two boxes are easy.
    rows = [line.split() for line in text.splitlines() if 'box-' in line]
    assert len(rows) == 2
    for row in rows:
        wrong = float(row[row.index('%') - 1])
        assert 0.0 <= wrong < 10.0, text
        # Rotation over the window by factorization of the object's tracks: a few degrees.
        window_error = float(row[row.index('%') + 2].rstrip('°'))
        assert 0.0 <= window_error < 10.0, text
    assert len(text.splitlines()) < 40


def test_report_names_objects_and_flags_identity_rotations(tmp_path):
    res = {'frames': 60, 'frame_topic': '/camera/image_raw', 'seconds': 3.0, 'fps': 20.0,
           'latency_ms': {'p50': 12.0, 'p99': 40.0}, 'misclassification': 0.0125,
           'frames_scored': 51, 'id_switches': 1, 'pose_error_deg': {'median': 2.0},
           'out': str(tmp_path / 'rec')}
    rows = [{'true': 0, 'id': 1, 'features': 65, 'misclassification': 0.0,
             'rotation_error_deg': 2.25, 'window_rotation_error_deg': 1.4, 'id_switches': 0},
            {'true': 1, 'id': -1, 'features': 82, 'misclassification': 1.0,
             'rotation_error_deg': None, 'id_switches': 1}]
    custom = {'ms_ros.objects': 'box-a,box-b', 'ms_ros.scene': 'two-bodies'}
    poses = {1: {0: np.eye(3), 1: np.eye(3)}, 2: {0: Rotation.from_rotvec([0, 0.1, 0]).as_matrix()}}
    text = demo.format_report(Path('bags/two_bodies'), res, rows, custom, {}, ['a note'], 5.0,
                              poses)
    lines = text.splitlines()
    row_a = next(line for line in lines if 'box-a (0)' in line).split()
    assert row_a[2:] == ['1', '65', '0.0', '%', '2.2°', '1.4°', '0']
    row_b = next(line for line in lines if 'box-b (1)' in line).split()
    assert row_b[2:] == ['-', '82', '100.0', '%', '-', '-', '1']
    assert next(line for line in lines if line.split()[:1] == ['all']).split() == \
        ['all', '147', '1.2', '%', '2.0°', '1']
    assert '2 of 3 published rotations are the identity' in text
    assert 'note: a note' in text and 'scene two-bodies' in text
    assert demo.identity_rotations({}) == (0, 0)
