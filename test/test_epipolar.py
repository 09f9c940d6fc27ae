"""Epipolar check of a window's labels (ms_ros.core.epipolar): exact under a pinhole camera."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.core.epipolar import WindowGeometry, sampson_distance

FOCAL, CENTRE = 500.0, np.array([320.0, 240.0])


def _project(points, frames, w, v, depth, rng, sigma=0.5, w0=(0.0, 0.0, 0.0)):
    """(frames, P, 2) pixel tracks of a rigid body turning at w rad/frame (after w0) and moving
    at v per frame, `depth` in front of a pinhole camera."""
    uv = []
    for t in range(frames):
        R = Rotation.from_rotvec(np.asarray(w0) + np.asarray(w) * t).as_matrix()
        Xc = points @ R.T + np.array([0.0, 0.0, depth]) + np.asarray(v) * t
        uv.append(FOCAL * Xc[:, :2] / Xc[:, 2:3] + CENTRE)
    return np.array(uv) + rng.normal(scale=sigma, size=(frames, len(points), 2))


def _box(rng, n, size=0.6):
    """n points on the faces of a cube of side `size` (so one face is a plane)."""
    p = rng.uniform(-size / 2, size / 2, size=(n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -size / 2, size / 2)
    return p, axis


def _two_boxes(rng, frames=30):
    a, _ = _box(rng, 100)
    b, _ = _box(rng, 80)
    A = _project(a + [-0.45, 0.0, 0.0], frames, [0.008, 0.004, 0.002], [0.0, 0.0, 0.002], 1.8, rng)
    B = _project(b + [0.45, 0.0, 0.0], frames, [-0.003, 0.008, -0.004], [0.002, 0.0, -0.002], 2.0, rng)
    return np.concatenate([A, B], axis=1), np.repeat([0, 1], [100, 80])


def test_sampson_distance_is_zero_on_the_epipolar_line_and_the_squared_distance_off_it():
    # F of a pure sideways translation: epipolar lines are the image rows.
    F = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    x1 = np.array([[10.0, 20.0], [30.0, 40.0]])
    x2 = np.array([[50.0, 20.0], [35.0, 43.0]])
    d = sampson_distance(F, x1, x2)
    # Off by 3 px across the line: half the offset on each view, so 3^2 / 2.
    assert d[0] == pytest.approx(0.0, abs=1e-12) and d[1] == pytest.approx(4.5)


def test_wrong_members_move_back_and_right_labels_stay():
    rng = np.random.default_rng(3)
    X, truth = _two_boxes(rng)
    geometry = WindowGeometry(X, np.full(X.shape[1], 0.5))
    assert np.array_equal(geometry.reassign(truth), truth)
    # A third of box A given to box B, as the affine fit does close to the camera.
    wrong = truth.copy()
    moved = rng.choice(100, 33, replace=False)
    wrong[moved] = 1
    fixed = geometry.reassign(wrong)
    assert np.mean(fixed == truth) >= 0.99, np.mean(fixed == truth)
    # Unlabelled features stay unlabelled; unseen ones keep their label.
    wrong[:5] = -1
    assert (geometry.reassign(wrong)[:5] == -1).all()


def test_features_rejected_by_a_planar_group_join_it_when_it_is_refitted_with_them():
    # Group 1 holds only one face of box A (a plane: its F is not determined, and a random one
    # of the family rejects A's other faces); group 0 holds box B and the rest of box A.
    rng = np.random.default_rng(5)
    a, axis = _box(rng, 150)
    b, _ = _box(rng, 90)
    A = _project(a + [-0.45, 0.0, 0.0], 30, [0.008, 0.004, 0.002], [0.0, 0.0, 0.002], 1.8, rng)
    B = _project(b + [0.45, 0.0, 0.0], 30, [-0.003, 0.008, -0.004], [0.002, 0.0, -0.002], 2.0, rng)
    X = np.concatenate([A, B], axis=1)
    truth = np.repeat([1, 0], [150, 90])
    face = (axis == 2) & (a[:, 2] < 0)
    labels = np.zeros(240, np.int64)
    labels[:150][face] = 1
    assert np.mean(labels == truth) < 0.8
    fixed = WindowGeometry(X, np.full(240, 0.5)).reassign(labels)
    # The partition is what counts (the group numbers may swap: ids come from the associator).
    agreement = max(np.mean(fixed == truth), np.mean(fixed == 1 - truth))
    assert agreement >= 0.97, agreement


def test_one_body_tells_a_split_box_from_two_boxes():
    rng = np.random.default_rng(7)
    X, truth = _two_boxes(rng)
    C = _project(_box(rng, 80)[0] + [0.0, 0.4, 0.0], 30, [0.0, -0.006, 0.006], [0.0, -0.003, 0.0], 2.6, rng)
    X = np.concatenate([X, C], axis=1)
    truth = np.append(truth, np.full(80, 2))
    geometry = WindowGeometry(X, np.full(X.shape[1], 0.5))
    a, b, c = truth == 0, truth == 1, truth == 2
    # Box A split in two is one body (box B's geometry gives the test its power) ...
    assert geometry.one_body(a, [b]) is True
    # ... two boxes as one group are not: left to the affine tests (None), never merged.
    assert geometry.one_body(a | b, [c]) is None
    # Without another group the window cannot show the test has power.
    assert geometry.one_body(a, []) is None


def test_accepted_share_is_one_for_rigid_groups_and_drops_with_a_mixed_one():
    rng = np.random.default_rng(3)
    X, truth = _two_boxes(rng)
    geometry = WindowGeometry(X, np.full(X.shape[1], 0.5))
    assert geometry.accepted_share(truth) >= 0.97
    # A third of box A in box B's group: B's F rejects them (or its own members).
    mixed = truth.copy()
    mixed[rng.choice(100, 33, replace=False)] = 1
    assert geometry.accepted_share(mixed) <= geometry.accepted_share(truth) - 0.1
    assert geometry.accepted_share(np.full(X.shape[1], -1)) == 0.0


def test_the_k_cut_becomes_the_one_merged_from_a_split_box_when_its_groups_are_not_rigid():
    # Close to the camera the affine fit's two-object cut can give part of box A to box B
    # while its three-object cut keeps B whole and splits A (perspective-closeup seeds 41, 86):
    # the pair of the three that one F explains, merged, is the better two-object cut.
    from ms_ros.core.online import _epipolar_outcome
    rng = np.random.default_rng(3)
    X, truth = _two_boxes(rng)
    mixed = truth.copy()
    mixed[:100][X[-1, :100, 0] > np.median(X[-1, :100, 0])] = 1     # A's right half with B
    fine = np.where(truth == 1, 2, 0)
    fine[:100][X[-1, :100, 1] > np.median(X[-1, :100, 1])] = 1      # A cut in two, B whole
    orders = {2: (mixed, 1.0, 0.5), 3: (fine, 0.9, 0.4)}
    labels, out, rigid, _ = _epipolar_outcome(mixed, orders, (X, np.full(X.shape[1], 0.5)), near={1, 2, 3})
    for got in (labels, out[2][0]):
        assert max(np.mean(got == truth), np.mean(got == 1 - truth)) >= 0.99
    assert rigid[2] is True
    # Right two-object cuts are left alone.
    labels, out, _, _ = _epipolar_outcome(truth, {2: (truth, 1.0, 0.5), 3: (fine, 0.9, 0.4)},
                                          (X, np.full(X.shape[1], 0.5)), near={1, 2, 3})
    assert np.array_equal(labels, truth) and np.array_equal(out[2][0], truth)


def test_one_body_leaves_bodies_translating_alike_to_the_affine_tests():
    # Two boxes translating along one direction at different speeds share one F (the focus of
    # expansion): one F accepts both, so the epipolar test must not call them one body.
    rng = np.random.default_rng(11)
    p, _ = _box(rng, 90)
    q, _ = _box(rng, 90)
    A = _project(p + [-0.5, 0.0, 0.0], 30, [0.0, 0.0, 0.0], [0.004, 0.0, 0.0], 2.0, rng)
    B = _project(q + [0.5, 0.0, 0.0], 30, [0.0, 0.0, 0.0], [0.008, 0.0, 0.0], 2.0, rng)
    C = _project(_box(rng, 80)[0], 30, [0.0, 0.01, 0.0], [0.0, 0.003, 0.0], 2.5, rng)
    X = np.concatenate([A, B, C], axis=1)
    truth = np.repeat([0, 1, 2], [90, 90, 80])
    geometry = WindowGeometry(X, np.full(X.shape[1], 0.5))
    assert geometry.one_body((truth == 0) | (truth == 1), [truth == 2]) is None
    # While a turning body split in two is still one body.
    assert geometry.one_body(truth == 2, [truth == 0]) is True


def test_the_node_parameter_and_the_config_files_choose_the_check():
    import pathlib

    import yaml

    from ms_ros.nodes.segmentation_node import PARAMS, make_online_segmenter
    # The OnlineSegmenter itself, in this process (segmenter_worker process would hold it in a child).
    values = {**{p.name: p.default for p in PARAMS}, 'segmenter_worker': 'thread'}
    assert values['epipolar_check'] == 'auto'
    # auto: with the perspective camera model only.
    assert make_online_segmenter(values).epipolar_check is False
    assert make_online_segmenter({**values, 'camera_model': 'perspective'}).epipolar_check is True
    assert make_online_segmenter({**values, 'epipolar_check': 'on'}).epipolar_check is True
    off = {**values, 'camera_model': 'perspective', 'epipolar_check': 'off'}
    assert make_online_segmenter(off).epipolar_check is False
    root = pathlib.Path(__file__).resolve().parents[1] / 'config'
    for name in ('segmentation_node.yaml', 'pipeline.yaml'):
        text = yaml.safe_load((root / name).read_text())
        found = [v['ros__parameters']['epipolar_check'] for v in text.values()
                 if 'epipolar_check' in v.get('ros__parameters', {})]
        assert found == ['auto'], (name, found)
