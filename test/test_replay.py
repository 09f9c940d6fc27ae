"""ms-replay end to end on the bundled bags, its bad-input handling, and the pure scoring."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.cli import replay
from ms_ros.core.replay_scoring import (
    ReplayFrame, frame_indices, pose_error_summary, relative_rotation_error_deg, score_replay,
    truth_from_labels, truth_from_mask)

try:
    import ms_ros.nodes.segmentation_node  # noqa: F401
    HAVE_SEGMENTER = True
except ImportError:
    HAVE_SEGMENTER = False


# -- scoring (no ROS) -------------------------------------------------------------------------
def test_truth_from_mask_rounds_to_pixels_and_skips_no_object():
    mask = np.full((4, 5), 255, np.uint8)
    mask[1, 2] = 0
    mask[3, 4] = 1
    truth = truth_from_mask([2.4, 3.6, 1.0, -0.6, 9.0, np.nan], [0.6, 2.5, 1.0, 0, 0, 0], mask)
    assert truth.tolist() == [0, 1, -1, -1, -1, -1]


def test_truth_from_labels_joins_by_id():
    assert truth_from_labels([5, 1, 9], [1, 5, 7], [0, 2, 1]).tolist() == [2, 0, -1]
    assert truth_from_labels([3], [], []).tolist() == [-1]


def test_score_replay_counts_errors_switches_and_pose_errors():
    rng = np.random.default_rng(0)
    truth = np.array([0] * 6 + [1] * 4)
    rot = [Rotation.from_rotvec([0, 0.05 * k, 0.02 * k]).as_matrix() for k in range(8)]
    frames = []
    for k in range(8):
        pred = np.where(truth == 0, 7, 3)
        if k >= 4:  # the segmenter swaps its ids at frame 4: two id switches
            pred = np.where(truth == 0, 3, 7)
        if k == 2:
            pred[0] = -1  # one unassigned feature: 10 % wrong in that frame
        A = Rotation.random(random_state=k).as_matrix()  # a fresh object frame every window
        est = {7: rot[k] @ A, 3: rot[k] @ A} if k < 4 else {3: rot[k] @ A, 7: rot[k] @ A}
        true_R = np.stack([rot[k], rot[k]])
        frames.append(ReplayFrame(k, pred, truth, est, true_R))
    frames.append(ReplayFrame(99, np.zeros(3), np.full(3, -1)))  # nothing scorable
    s = score_replay(frames, pose_lag=1, min_pose_lag=1)
    assert s['frames_scored'] == 8
    assert s['misclassification_per_frame'][2] == (2, pytest.approx(0.1))
    assert s['misclassification'] == pytest.approx(0.1 / 8)
    assert s['id_switches'] == 2
    # Per-window object frames A differ: with a changing A, relative rotations are wrong ...
    assert s['pose_error_deg']['n'] > 0 and s['pose_error_deg']['max'] > 10
    # ... and with one consistent object frame they are exact.
    A = Rotation.random(random_state=1).as_matrix()
    for k, fr in enumerate(frames[:8]):
        fr.est_poses = {p: rot[k] @ A for p in fr.est_poses}
    s = score_replay(frames, pose_lag=2, min_pose_lag=1)
    # Tracks are (true object, output id): the swap at frame 4 splits each object in two tracks
    # of 4 frames, 2 pairs each.
    assert s['pose_error_deg']['n'] == 8 and s['pose_error_deg']['lag'] == 2
    assert s['pose_error_deg']['max'] < 1e-6
    assert [(o['true'], o['ids'], o['n']) for o in s['pose_error_deg']['per_object']] == [
        (0, [3, 7], 4), (1, [3, 7], 4)]
    # The default lag (30, at least 10) finds no track long enough in 8 frames.
    assert score_replay(frames)['pose_error_deg']['n'] == 0



def test_an_object_that_lost_its_label_for_a_frame_makes_no_switch_until_it_gets_another():
    # A leaving box's last two points: unassigned in frame 1 while another object's points carry
    # a spare label (3), back on their own label in frame 2, then on a new one in frame 3.
    truth = np.array([0, 0, 0, 0, 1, 1])
    preds = [[4, 4, 4, 4, 9, 9], [4, 4, 4, 3, -1, -1], [4, 4, 4, 3, 9, 9], [4, 4, 4, 4, 6, 6]]
    s = score_replay([ReplayFrame(k, np.array(p), truth) for k, p in enumerate(preds)])
    assert s['id_switches'] == 1

def _track(R_true, R_est, stamps):
    truth = np.zeros(6, np.int64)
    return [ReplayFrame(int(s), np.full(6, 4), truth, {4: Re}, Rt[None])
            for s, Re, Rt in zip(stamps, R_est, R_true)]


def test_pose_score_is_the_relative_rotation_over_the_window():
    f = np.arange(40)
    R = Rotation.from_rotvec(np.column_stack([0.01 * f, 0.02 * f, 0.005 * f])).as_matrix()
    stamps = 1_000_000_000 + f * 33_333_333
    flip = np.diag([1.0, 1.0, -1.0])
    # Exact up to a constant gauge and the depth mirror: error 0 over 30 frames (10 pairs).
    est = flip @ R @ flip @ Rotation.random(random_state=3).as_matrix()
    s = pose_error_summary(_track(R, est, stamps))
    assert s['lag'] == 30 and s['n'] == 10 and s['max'] < 1e-6
    # The mirror is one choice per track, not per pair: a chain that flips halfway is wrong.
    half = np.concatenate([est[:20], R[20:]])
    assert pose_error_summary(_track(R, half, stamps))['median'] > 5
    # A drift of 0.1 degrees per frame (about the object's z axis): 3 degrees over the window.
    drift = R @ Rotation.from_rotvec(np.outer(np.radians(0.1) * f, [0, 0, 1])).as_matrix()
    per = pose_error_summary(_track(R, drift, stamps))['per_object']
    assert per == [{'true': 0, 'ids': [4], 'lag': 30, 'n': 10, 'median': pytest.approx(3.0, abs=0.05),
                    'max': pytest.approx(3.0, abs=0.05)}]
    # Dropped frames keep their place on the clock: without frame 5, pair (5, 35) is skipped,
    # not shifted.
    frames = _track(R, drift, stamps)
    del frames[5]
    dropped = pose_error_summary(frames)
    assert dropped['n'] == 9 and dropped['median'] == pytest.approx(3.0, abs=0.05)
    # A short track (15 frames) is scored over its longest lag, 14.
    per = pose_error_summary(_track(R[:15], drift[:15], stamps[:15]))['per_object'][0]
    assert per['lag'] == 14 and per['n'] == 1 and per['median'] == pytest.approx(1.4, abs=0.05)
    # Below 10 frames of lag there is no score.
    assert pose_error_summary(_track(R[:10], drift[:10], stamps[:10]))['n'] == 0
    assert frame_indices(stamps[[0, 1, 3, 4]]).tolist() == [0, 1, 3, 4]


def test_relative_rotation_error_ignores_depth_reversal():
    R0 = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix()
    R1 = Rotation.from_rotvec([0.3, -0.1, 0.2]).as_matrix()
    flip = np.diag([1.0, 1.0, -1.0])
    assert relative_rotation_error_deg(flip @ R0 @ flip, flip @ R1 @ flip, R0, R1) < 1e-6
    wrong = Rotation.from_rotvec([0, 0, np.radians(10)]).as_matrix() @ R1
    assert relative_rotation_error_deg(R0, wrong, R0, R1) == pytest.approx(10, abs=1e-6)


# -- bad input --------------------------------------------------------------------------------
def _run(capsys, *argv):
    try:
        code = replay.main(list(map(str, argv)))
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _assert_one_line_error(code, out, err, *needles):
    assert code == 2 and out == ''
    assert err.count('\n') == 1 and 'Traceback' not in err and err.startswith('ms-replay: ')
    for needle in needles:
        assert needle in err


def test_missing_truncated_and_imageless_bags_exit_2(capsys, tmp_path, repo_root):
    _assert_one_line_error(*_run(capsys, tmp_path / 'nope'), 'nope', 'no such file')
    mcap = next((repo_root / 'bags' / 'two_bodies').glob('*.mcap'))
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    _assert_one_line_error(*_run(capsys, cut), 'cut.mcap')
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from ms_ros.bagio.writer import BagWriter
    with BagWriter(tmp_path / 'noimg') as w:
        w.write(w.add_topic('/chatter', 'std_msgs/msg/String'), 1, serialize_message(String()))
    _assert_one_line_error(*_run(capsys, tmp_path / 'noimg'), 'no image topic')
    _assert_one_line_error(*_run(capsys, repo_root / 'bags' / 'two_bodies', '--image-topic',
                                 '/camera/camera_info', '--out', tmp_path / 'o'), 'not an image')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('just a string')
    _assert_one_line_error(*_run(capsys, repo_root / 'bags' / 'two_bodies', '--params', bad,
                                 '--out', tmp_path / 'o'), 'bad.yaml')
    bad.write_text('tracker_node:\n  ros__parameters:\n    max_features: many\n')
    _assert_one_line_error(*_run(capsys, repo_root / 'bags' / 'two_bodies', '--params', bad,
                                 '--out', tmp_path / 'o'), 'bad.yaml', 'max_features')
    _assert_one_line_error(*_run(capsys, repo_root / 'bags' / 'two_bodies', '--rate', '-1'),
                           '--rate')


def test_damaged_chunk_gives_a_clean_partial_replay(capsys, tmp_path, repo_root):
    import shutil
    bag = tmp_path / 'dmg'
    shutil.copytree(repo_root / 'bags' / 'two_bodies', bag)
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 2000] = bytes(b ^ 0x5A for b in data[middle:middle + 2000])
    mcap.write_bytes(bytes(data))
    code, stdout, err = _run(capsys, bag, '--no-segmenter', '--json', '--out', tmp_path / 'o')
    assert code == 0 and 'Traceback' not in err
    res = json.loads(stdout)
    assert 0 < res['frames'] < 60 and 'damaged' in res['bag_error']
    assert res['recorded']['/features'] == res['frames']


# -- end to end -------------------------------------------------------------------------------
def _features_in(path):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image, PointCloud2
    from msg_conversions.stamps import stamp_to_ns
    from ms_ros.bagio.reader import open_bag
    stamps = {'/features': [], '/camera/image_raw': []}
    with open_bag(path) as r:
        for topic, _, _, raw in r.messages(topics=set(stamps)):
            cls = PointCloud2 if topic == '/features' else Image
            stamps[topic].append(stamp_to_ns(deserialize_message(raw, cls).header.stamp))
    return stamps


# A short window and a segmentation every 10 frames keep these runs to seconds.
FAST_PARAMS = """
segmentation_node:
  ros__parameters:
    run_every: 10
    window_frames: 15
    min_frames: 8
    first_model_fits: 1
    min_track_frames: 8
"""


def _replay_json(capsys, tmp_path, bag, *extra):
    params = tmp_path / 'fast.yaml'
    params.write_text(FAST_PARAMS)
    out = tmp_path / 'rec'
    code, stdout, err = _run(capsys, bag, '--out', out, '--json', '--params', params, *extra)
    assert code == 0, err
    res = json.loads(stdout)
    assert res['out'] == str(out)
    return res, out


def test_replay_image_bag_json(capsys, tmp_path, repo_root):
    res, out = _replay_json(capsys, tmp_path, repo_root / 'bags' / 'two_bodies')
    assert res['frames'] == 60 and res['ack_timeouts'] == 0
    assert res['latency_ms']['p50'] is not None and res['latency_ms']['p99'] >= res['latency_ms']['p50']
    # One features message per image, with the image's stamp, recorded next to the inputs.
    stamps = _features_in(out)
    assert stamps['/features'] == stamps['/camera/image_raw'] and len(stamps['/features']) == 60
    assert res['recorded']['/ground_truth/mask'] == 60
    if not HAVE_SEGMENTER:
        assert res['misclassification'] is None
        pytest.skip('ms_ros.nodes.segmentation_node not available yet: segmentation unscored')
    # Rate 0 drops nothing: every frame after the window filled is labelled.
    assert res['recorded']['/segmentation/labels'] == 60 - 8 + 1
    assert res['recorded']['/segmentation/poses'] == res['recorded']['/segmentation/labels']
    assert res['frames_scored'] == res['recorded']['/segmentation/labels']
    assert len(res['misclassification_per_frame']) == res['frames_scored']
    assert res['misclassification'] < 0.05
    assert res['id_switches'] <= 1
    # Published rotations, chained across windows, against the truth over the 30-frame window.
    pose = res['pose_error_deg']
    assert pose['lag'] == 30 and pose['n'] > 0 and pose['median'] < 5
    assert [o['true'] for o in pose['per_object']] == [0, 1]
    # Scored from the messages as they were recorded: the same as from the bag (true masks).
    assert replay.score_recording(out) == _scored(res)


def _scored(res):
    """The part of a replay result that score_recording computes."""
    run = {'bag', 'out', 'frames', 'frame_topic', 'seconds', 'fps', 'latency_ms', 'ack_timeouts',
           'recorded', 'segmenter', 'bag_error', 'camera_model_from_bag'}
    return {k: v for k, v in res.items() if k not in run}


@pytest.mark.skipif(not HAVE_SEGMENTER, reason='ms_ros.nodes.segmentation_node not available yet')
def test_replay_on_the_single_threaded_executor_one_frame_at_a_time(capsys, tmp_path, repo_root):
    """The earlier configuration (rclpy's SingleThreadedExecutor, one frame in flight) still works."""
    res, out = _replay_json(capsys, tmp_path, repo_root / 'bags' / 'three_bodies_features',
                            '--executor', 'single', '--max-in-flight', '1')
    assert res['frames'] == 90 and res['ack_timeouts'] == 0
    assert res['recorded']['/segmentation/labels'] == 90 - 8 + 1
    assert 0 <= res['misclassification'] < 0.67
    assert replay.score_recording(out) == _scored(res)


@pytest.mark.skipif(not HAVE_SEGMENTER, reason='ms_ros.nodes.segmentation_node not available yet')
def test_replay_feature_bag_scores_against_truth_labels(capsys, tmp_path, repo_root):
    res, out = _replay_json(capsys, tmp_path, repo_root / 'bags' / 'three_bodies_features')
    assert res['frames'] == 90 and res['ack_timeouts'] == 0
    assert res['frame_topic'] == '/features' and '/features' in res['recorded']
    assert res['recorded']['/segmentation/labels'] == 90 - 8 + 1
    assert res['frames_scored'] == res['recorded']['/segmentation/labels']
    assert 0 <= res['misclassification'] < 0.67  # better than chance with three objects
    # The scores are a pure function of the recording.
    again = replay.score_recording(out)
    assert again['misclassification'] == res['misclassification']
    assert again['id_switches'] == res['id_switches']


def test_replay_with_default_parameters_in_its_own_domain(capsys, tmp_path, repo_root):
    """The bundled three-body feature bag through the nodes as installed: accurate, stable ids, poses."""
    import os
    from ms_ros.nodes.segmentation_node import PARAMS
    domain = (int(os.environ.get('ROS_DOMAIN_ID', '0')) + 37) % 200
    out = tmp_path / 'rec'
    code, stdout, err = _run(capsys, repo_root / 'bags' / 'three_bodies_features', '--out', out,
                             '--json', '--domain-id', domain)
    assert code == 0, err
    res = json.loads(stdout)
    from ms_ros.core.online import _FIRST_MODEL_WAIT_FRAMES
    first = {p.name: p.default for p in PARAMS}['min_frames']
    # Every frame from the first labels, which wait for two fits agreeing on the object count.
    assert (90 - first + 1 - _FIRST_MODEL_WAIT_FRAMES <= res['recorded']['/segmentation/labels']
            <= 90 - first + 1)
    assert res['misclassification'] < 0.03
    assert res['id_switches'] <= 1
    assert len(res['pose_error_deg']['per_object']) == 3
    assert res['pose_error_deg']['median'] < 3.0


# -- ms-pipeline ------------------------------------------------------------------------------
@pytest.mark.skipif(not HAVE_SEGMENTER, reason='ms_ros.nodes.segmentation_node not available yet')
def test_pipeline_runs_live_with_ros_args_and_stops_cleanly():
    import signal
    import subprocess
    import sys
    import time

    import cv2
    import rclpy
    import rclpy.executors
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, PointCloud2
    from msg_conversions.image import numpy_to_image
    from msg_conversions.stamps import make_header, stamp_to_ns

    proc = subprocess.Popen(
        [sys.executable, '-m', 'ms_ros.cli.pipeline', '--ros-args', '-r', '/camera/image_raw:=/t/img',
         '-p', 'segmentation_node:window_frames:=8', '-p', 'segmentation_node:min_frames:=4',
         '-p', 'segmentation_node:min_track_frames:=4'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('camera', context=context)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(Image, '/t/img', reliable)
        got = {'/features': [], '/segmentation/labels': []}
        for topic, seen in got.items():
            node.create_subscription(PointCloud2, topic, lambda m, s=seen: s.append(m), reliable)

        def spin_until(cond, timeout):
            deadline = time.monotonic() + timeout
            while not cond() and time.monotonic() < deadline and proc.poll() is None:
                executor.spin_once(timeout_sec=0.02)
            return cond()
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        assert spin_until(lambda: pub.get_subscription_count() >= 1
                          and node.count_publishers('/segmentation/labels') >= 1, 30.0), \
            proc.stderr.read() if proc.poll() is not None else 'pipeline never subscribed'
        rng = np.random.default_rng(0)
        tex = cv2.GaussianBlur(rng.random((120, 200)).astype(np.float32), (0, 0), 1.5)
        tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
        # (Labels start once two fits agree on the count, at most _FIRST_MODEL_WAIT_FRAMES
        # frames after min_frames: 4 + 15 < 24.)
        for k in range(24):
            frame = cv2.warpAffine(tex, np.float32([[1, 0, -k], [0, 1, 0]]), (160, 120))
            pub.publish(numpy_to_image(frame.astype(np.uint8), 'mono8', make_header(1000 + k)))
            n = len(got['/features'])
            spin_until(lambda: len(got['/features']) > n, 2.0)
        assert spin_until(lambda: len(got['/segmentation/labels']) >= 1, 10.0)
        stamps = [stamp_to_ns(m.header.stamp) for m in got['/features']]
        # Discovery may still be completing on the pipeline's side for the very first frame.
        assert stamps == list(range(stamps[0], 1024)) and stamps[0] <= 1001
        assert stamp_to_ns(got['/segmentation/labels'][-1].header.stamp) in range(1000, 1024)
        node.destroy_node()
    finally:
        context.try_shutdown()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0 and 'Traceback' not in err, err


def test_the_segmenter_takes_the_bag_camera_unless_the_parameters_choose(capsys, tmp_path, repo_root):
    # ms-synth records the scene's camera in the bag's metadata; a pinhole scene has no affine model.
    assert replay.bag_camera_model(repo_root / 'bags' / 'transparent_features') == 'orthographic'
    assert replay.bag_camera_model(repo_root / 'bags' / 'two_bodies') == 'weak-perspective'
    assert replay.bag_camera_model(tmp_path) is None
    pinhole = tmp_path / 'pinhole'
    pinhole.mkdir()
    (pinhole / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  custom_data:\n'
                                            '    ms_ros.camera_model: pinhole\n')
    assert replay.bag_camera_model(pinhole) == 'perspective'     # close-ups: 4-D subspaces
    res, _ = _replay_json(capsys, tmp_path, repo_root / 'bags' / 'transparent_features')
    assert res['camera_model_from_bag'] == 'orthographic'
    chosen = tmp_path / 'chosen.yaml'
    chosen.write_text(FAST_PARAMS + '    camera_model: weak-perspective\n')
    code, stdout, err = _run(capsys, repo_root / 'bags' / 'transparent_features', '--out', tmp_path / 'rec2',
                             '--json', '--params', chosen)
    assert code == 0, err
    assert json.loads(stdout)['camera_model_from_bag'] is None
