"""Synthetic scenes and ms-synth bags: determinism, layout, ground truth that fits the images."""
import subprocess
import sys

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from msg_conversions.clouds import cloud_to_features, cloud_to_labels
from msg_conversions.image import image_to_numpy
from msg_conversions.poses import msg_to_poses, quaternion_to_rotation
from msg_conversions.stamps import stamp_to_ns
from ms_ros.cli.synth import main as synth_main
from ms_ros.synth.bags import FRAME_RATE, START_NS, frame_stamp_ns
from ms_ros.synth.scene import NO_OBJECT
from ms_ros.synth.scenes import SCENES, build_scene

IMAGE_TOPICS = {'/camera/image_raw': 'sensor_msgs/msg/Image',
                '/camera/camera_info': 'sensor_msgs/msg/CameraInfo',
                '/ground_truth/mask': 'sensor_msgs/msg/Image',
                '/ground_truth/poses': 'geometry_msgs/msg/PoseArray'}
FEATURE_TOPICS = {'/features': 'sensor_msgs/msg/PointCloud2',
                  '/ground_truth/labels': 'sensor_msgs/msg/PointCloud2',
                  '/ground_truth/poses': 'geometry_msgs/msg/PoseArray',
                  '/camera/camera_info': 'sensor_msgs/msg/CameraInfo'}
IMAGE_ARGS = ['two-bodies', '--seed', '3', '--frames', '20', '--width', '320', '--height', '240']
FEATURE_ARGS = ['two-bodies', '--seed', '5', '--frames', '40', '--camera', 'orthographic',
                '--features']


def _read(bag):
    """{topic: [(log_time, message), ...]} and {topic: msgtype}."""
    out, types = {}, {}
    with AnyReader([bag]) as reader:
        for conn in reader.connections:
            types[conn.topic] = conn.msgtype
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out, types


def _to_rclpy(msg, cls):
    """rosbags message -> rclpy message through CDR, to reuse msg_conversions."""
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    name = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'
    return deserialize_message(bytes(store.serialize_cdr(msg, name)), cls)


@pytest.fixture(scope='module')
def image_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp('img') / 'bag'
    assert synth_main(IMAGE_ARGS + ['--out', str(out)]) == 0
    return out


@pytest.fixture(scope='module')
def image_data(image_bag):
    return _read(image_bag)


@pytest.fixture(scope='module')
def feature_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp('feat') / 'bag'
    assert synth_main(FEATURE_ARGS + ['--out', str(out)]) == 0
    return out


def test_list_names_every_scene(capsys):
    assert synth_main(['--list']) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == list(SCENES)
    for required in ('two-bodies', 'three-bodies', 'planar-linear', 'moving-camera',
                     'enter-leave', 'occlusion', 'perspective-closeup', 'transparent'):
        assert required in SCENES
    assert all(len(line.split()) > 3 for line in lines)


def test_unknown_scene_is_one_line_exit_2(tmp_path):
    out = tmp_path / 'x'
    proc = subprocess.run([sys.executable, '-m', 'ms_ros.cli.synth', 'no-such-scene', '--seed',
                           '1', '--out', str(out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count('\n') == 1 and 'unknown scene' in proc.stderr
    assert 'no-such-scene' in proc.stderr and 'Traceback' not in proc.stderr
    assert not out.exists()


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert synth_main(['two-bodies', '--out', str(tmp_path / 'a'), '--frames', '1']) == 2
    assert synth_main(['two-bodies']) == 2
    (tmp_path / 'exists').mkdir()
    (tmp_path / 'exists' / 'keep.txt').write_text('x')
    assert synth_main(['two-bodies', '--out', str(tmp_path / 'exists'), '--force']) == 2
    assert (tmp_path / 'exists' / 'keep.txt').exists()
    with pytest.raises(SystemExit) as err:
        synth_main(['two-bodies', '--out', str(tmp_path / 'b'), '--camera', 'fisheye'])
    assert err.value.code == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 4 and all(e.startswith('ms-synth: error:') for e in errors)


def test_same_seed_same_bytes_across_processes(tmp_path, image_bag):
    # A second process: rclpy's uninitialised CDR padding differs there, the bag must not.
    out = tmp_path / 'bag'
    subprocess.run([sys.executable, '-m', 'ms_ros.cli.synth', *IMAGE_ARGS, '--out', str(out)],
                   check=True, capture_output=True, timeout=120)
    for name in ('bag.mcap', 'metadata.yaml'):
        assert (out / name).read_bytes() == (image_bag / name).read_bytes(), name
    other = tmp_path / 'other' / 'bag'
    argv = IMAGE_ARGS[:1] + ['--seed', '4'] + IMAGE_ARGS[3:] + ['--out', str(other)]
    assert synth_main(argv) == 0
    assert (other / 'bag.mcap').read_bytes() != (image_bag / 'bag.mcap').read_bytes()


def test_image_bag_types_counts_and_stamps(image_data):
    data, types = image_data
    assert types == IMAGE_TOPICS
    assert {t: len(m) for t, m in data.items()} == {t: 20 for t in IMAGE_TOPICS}
    expected = [frame_stamp_ns(k) for k in range(20)]
    assert expected[0] == START_NS and frame_stamp_ns(FRAME_RATE) - START_NS == 10**9
    for topic, msgs in data.items():
        assert [t for t, _ in msgs] == expected, topic
        assert [stamp_to_ns(m.header.stamp) for _, m in msgs] == expected, topic
    img = data['/camera/image_raw'][0][1]
    mask = data['/ground_truth/mask'][0][1]
    assert (img.width, img.height, img.encoding) == (320, 240, 'mono8')
    assert (mask.width, mask.height, mask.encoding) == (320, 240, 'mono8')
    assert all(len(m.poses) == 2 for _, m in data['/ground_truth/poses'])
    info = data['/camera/camera_info'][0][1]
    assert (info.width, info.height) == (320, 240) and info.k[0] == 320.0


def test_masks_consistent_with_poses(image_data):
    data, _ = image_data
    K = np.array(data['/camera/camera_info'][0][1].k).reshape(3, 3)
    for (_, mask_msg), (_, poses) in zip(data['/ground_truth/mask'], data['/ground_truth/poses']):
        mask = np.frombuffer(mask_msg.data, np.uint8).reshape(mask_msg.height, mask_msg.width)
        assert set(np.unique(mask)) <= {0, 1, NO_OBJECT}
        for k, pose in enumerate(poses.poses):
            x = np.array([pose.position.x, pose.position.y, pose.position.z])
            # Weak perspective at the centroid's depth maps the centroid like a pinhole.
            u, v, w = K @ x
            assert mask[int(round(v / w)), int(round(u / w))] == k
            q = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
            R = quaternion_to_rotation(np.array(q))
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_objects_are_textured_for_klt(image_data):
    data, _ = image_data
    for (_, img_msg), (_, mask_msg) in list(zip(data['/camera/image_raw'],
                                               data['/ground_truth/mask']))[::6]:
        img = np.frombuffer(img_msg.data, np.uint8).reshape(240, 320)
        mask = np.frombuffer(mask_msg.data, np.uint8).reshape(240, 320)
        for k in (0, 1):
            inner = cv2.erode((mask == k).astype(np.uint8), np.ones((5, 5), np.uint8))
            corners = cv2.goodFeaturesToTrack(img, 1000, 0.01, 5, mask=inner)
            assert corners is not None and len(corners) >= 60, (k, 0 if corners is None else
                                                                len(corners))
        background = cv2.erode((mask == NO_OBJECT).astype(np.uint8), np.ones((9, 9), np.uint8))
        # The static backdrop is not an object: a tracker should find (almost) nothing there.
        corners = cv2.goodFeaturesToTrack(img, 1000, 0.01, 5)[:, 0].astype(int)
        on_background = background[corners[:, 1], corners[:, 0]].sum()
        assert on_background <= 0.02 * len(corners), (on_background, len(corners))


@pytest.mark.parametrize('name', list(SCENES))
def test_every_scene_renders_trackable_smooth_objects(name):
    scene = build_scene(name, seed=2, width=320, height=240)
    n = scene.n_objects
    for t in (0, 40):
        img, mask = scene.render(t)
        assert img.shape == (240, 320) and img.dtype == np.uint8
        assert set(np.unique(mask)) <= set(range(n)) | {NO_OBJECT}
        for k in range(n):
            inside = mask == k
            area = int(inside.sum())
            # Cut by the image border (but not a backdrop filling the view).
            on_border = area < 0.5 * mask.size and (inside[[0, -1]].any() or
                                                     inside[:, [0, -1]].any())
            if on_border or area < (600 if scene.bodies[k].transparent else 1500):
                continue  # partly out of view, or mostly hidden, at this frame
            corners = cv2.goodFeaturesToTrack(img, 1000, 0.01, 5,
                                              mask=(mask == k).astype(np.uint8))
            # A transparent cloud is its spots (as few as the paper's 33): most must give a corner.
            body = scene.bodies[k]
            need = int(0.6 * len(body.points)) if body.transparent else 60
            assert corners is not None and len(corners) >= need, (name, t, k, len(corners))
    # Smooth motion at 640 x 480: a few px and under a degree per frame.
    full = build_scene(name, seed=2)
    R0, x0 = full.poses(0)
    for t in range(1, 60):
        R1, x1 = full.poses(t)
        assert R1.shape == (n, 3, 3) and x1.shape == (n, 3)
        uv0 = np.array([full.camera.project(x0[k], x0[k][2]) for k in range(n)])
        uv1 = np.array([full.camera.project(x1[k], x1[k][2]) for k in range(n)])
        assert np.linalg.norm(uv1 - uv0, axis=1).max() < 6.0, (name, t)
        angles = np.arccos(np.clip((np.trace(R1 @ R0.transpose(0, 2, 1), axis1=1, axis2=2) - 1)
                                   / 2, -1, 1))
        assert np.degrees(angles).max() < 1.0, (name, t)
        R0, x0 = R1, x1


def test_enter_leave_and_occlusion_happen():
    scene = build_scene('enter-leave', seed=1, width=160, height=120)
    area = np.array([[(scene.render(t, image=False)[1] == k).sum() for k in range(3)]
                     for t in range(0, 60, 3)])
    assert area[0, 0] < 0.4 * area[:, 0].max()    # 'entering' starts mostly outside
    assert area[-1, 2] < 0.4 * area[:, 2].max()   # 'leaving' ends mostly outside
    occ = build_scene('occlusion', seed=1, width=160, height=120)
    far = np.array([(occ.render(t, image=False)[1] == 0).sum() for t in range(0, 90, 3)])
    assert far.min() < 0.8 * far.max()


def test_moving_camera_background_is_object_0():
    scene = build_scene('moving-camera', seed=1, width=160, height=120)
    _, m0 = scene.render(0, image=False)
    _, m1 = scene.render(50, image=False)
    assert (m0 == 0).mean() > 0.4 and (m1 == 0).mean() > 0.4 and NO_OBJECT not in m0
    R0, x0 = scene.poses(0)
    R1, x1 = scene.poses(50)
    assert np.linalg.norm(x1[0] - x0[0]) > 0.2  # the static background moves in the camera frame


def test_colour_scene_is_rgb8():
    scene = build_scene('three-bodies', seed=1, width=160, height=120, colour=True)
    img, _ = scene.render(0)
    assert scene.encoding == 'rgb8' and img.shape == (120, 160, 3)
    assert np.abs(img[..., 0].astype(int) - img[..., 2]).mean() > 3


def test_feature_bag_layout_and_ground_truth(feature_bag):
    from sensor_msgs.msg import PointCloud2
    data, types = _read(feature_bag)
    assert types == FEATURE_TOPICS
    assert {t: len(m) for t, m in data.items()} == {t: 40 for t in FEATURE_TOPICS}
    tracks = {}
    frames_of = {}
    for k, ((tf, fmsg), (tl, lmsg)) in enumerate(zip(data['/features'],
                                                     data['/ground_truth/labels'])):
        assert tf == tl == frame_stamp_ns(k) == stamp_to_ns(fmsg.header.stamp)
        feats = cloud_to_features(_to_rclpy(fmsg, PointCloud2))
        labels = cloud_to_labels(_to_rclpy(lmsg, PointCloud2))
        assert len(np.unique(feats['id'])) == len(feats) >= 120
        assert np.array_equal(feats['id'], labels['id'])
        assert np.array_equal(feats['u'], labels['u']) and np.array_equal(feats['v'], labels['v'])
        assert set(np.unique(labels['label'])) == {0, 1}
        assert ((feats['sigma'] >= 0.3) & (feats['sigma'] <= 0.8)).all()
        for i, lab, u, v in zip(labels['id'], labels['label'], labels['u'], labels['v']):
            tracks.setdefault(int(i), (int(lab), {}))[1][k] = (u, v)
            frames_of.setdefault(int(i), []).append(k)
    # Features come and go: tracks end early and start late, frames within a track contiguous.
    assert any(f[-1] < 39 for f in frames_of.values())
    assert any(f[0] > 0 for f in frames_of.values())
    assert all(f == list(range(f[0], f[-1] + 1)) for f in frames_of.values())
    # Orthographic rigid motion: each object's complete tracks span a rank-4 W (eq. 1-2).
    for obj in (0, 1):
        full = [np.array([obs[k] for k in range(40)]) for lab, obs in tracks.values()
                if lab == obj and len(obs) == 40]
        assert len(full) >= 20
        W = np.concatenate([np.stack(full, 1)[:, :, 0], np.stack(full, 1)[:, :, 1]])
        s = np.linalg.svd(W - W.mean(axis=1, keepdims=True), compute_uv=False)
        rms = lambda r: np.sqrt((s[r:] ** 2).sum() / W.size)  # noqa: E731
        # Rank 3 after centring: a noise-level residual at rank 3, a large one at rank 2.
        assert rms(3) < 0.9 and rms(2) > 2.5 * rms(3), (rms(3), rms(2))


def test_feature_poses_match_scene(feature_bag):
    from geometry_msgs.msg import PoseArray
    data, _ = _read(feature_bag)
    scene = build_scene('two-bodies', seed=5, camera_model='orthographic')
    for k in (0, 17, 39):
        R, x = msg_to_poses(_to_rclpy(data['/ground_truth/poses'][k][1], PoseArray))
        R_true, x_true = scene.poses(k)
        assert np.allclose(R, R_true, atol=1e-9) and np.allclose(x, x_true, atol=1e-12)


def test_transparent_features_are_all_visible():
    from ms_ros.synth.bags import FeatureTracks
    scene = build_scene('transparent', seed=0)
    tracks = FeatureTracks(scene, np.random.default_rng(0), drop_rate=0.0)
    for t in range(3):
        ids, uv, sigma, labels = tracks.step(t)
        assert np.bincount(labels).tolist() == [len(b.points) for b in scene.bodies]
    assert ids.tolist() == list(range(len(ids)))  # no drops, no occlusion: ids never change


def test_image_to_numpy_roundtrip_of_bag_frames(image_data):
    from sensor_msgs.msg import Image
    data, _ = image_data
    mask = image_to_numpy(_to_rclpy(data['/ground_truth/mask'][5][1], Image))
    scene = build_scene('two-bodies', seed=3, width=320, height=240)
    img, mask_true = scene.render(5)
    assert np.array_equal(mask, mask_true)
    assert np.array_equal(image_to_numpy(_to_rclpy(data['/camera/image_raw'][5][1], Image)), img)


def test_bundled_bags_are_documented_and_well_formed(repo_root):
    import shlex
    from ms_ros.synth.make_bundled_bags import BUNDLED
    readme = (repo_root / 'bags' / 'README.md').read_text()
    total = 0
    for name, args, _ in BUNDLED:
        bag = repo_root / 'bags' / name
        assert f'`ms-synth {args} --out bags/{name}`' in readme
        argv = shlex.split(args)
        frames = int(argv[argv.index('--frames') + 1])
        with AnyReader([bag]) as reader:
            counts = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        topics = FEATURE_TOPICS if '--features' in argv else IMAGE_TOPICS
        assert counts == {t: (ty, frames) for t, ty in topics.items()}, name
        total += sum(f.stat().st_size for f in bag.iterdir())
    assert total < 8e6


def test_bundled_bag_is_reproducible_from_its_seed(repo_root, tmp_path):
    import shlex
    from ms_ros.synth.make_bundled_bags import BUNDLED
    name, args, _ = min(BUNDLED, key=lambda b: (repo_root / 'bags' / b[0] / f'{b[0]}.mcap')
                        .stat().st_size)
    out = tmp_path / name
    assert synth_main(shlex.split(args) + ['--out', str(out)]) == 0
    for f in ('metadata.yaml', f'{name}.mcap'):
        assert (out / f).read_bytes() == (repo_root / 'bags' / name / f).read_bytes(), f


@pytest.mark.parametrize('name', ['two-bodies', 'three-bodies', 'occlusion', 'enter-leave'])
def test_boxes_start_turned_to_show_more_than_one_face(name):
    # A box seen face-on is a plane to an affine camera (its tilt is seen to second order only);
    # the box scenes start every box with each face at 30 degrees or more from the line of sight.
    cos30 = np.cos(np.radians(30.0))
    for seed in range(12):
        R, _ = build_scene(name, seed=seed, width=160, height=120).poses(0)
        assert np.abs(R[:, 2, :]).max() <= cos30 + 1e-9, (name, seed, np.abs(R[:, 2, :]).max(axis=1))
    # Drawn uniformly instead, about a third of the boxes start closer to face-on than that.
    from ms_ros.synth.geometry import random_rotation
    rng = np.random.default_rng(0)
    frontal = np.mean([np.abs(random_rotation(rng)[2]).max() > cos30 for _ in range(2000)])
    assert 0.2 < frontal < 0.5, frontal


def test_klt_frames_skip_dropped_frames_before_the_tracker():
    """keep(k) False: no render, no tracking, None in the frame's place; the tracker's next
    frame then spans the gap (a stream that lost frames)."""
    from ms_ros.synth.frames import klt_frames
    from ms_ros.synth.scenes import build_scene
    scene = build_scene('two-bodies', seed=3)
    full = list(klt_frames(scene, 6))
    gap = list(klt_frames(scene, 6, keep=lambda k: k not in (2, 3)))
    assert [f is None for f in gap] == [False, False, True, True, False, False]
    np.testing.assert_array_equal(gap[1][0], full[1][0])       # same tracks up to the gap
    # Across the gap the tracks moved two frames' worth at once and most survive it.
    common = np.intersect1d(gap[4][0], gap[1][0])
    assert common.size >= 0.8 * gap[1][0].size
