"""segmentation_node with real rclpy: a private context, one executor, synthetic /features, deadlines."""
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2, PointField
from visualization_msgs.msg import Marker, MarkerArray

from msg_conversions.clouds import cloud_to_labels, features_to_cloud, make_features
from msg_conversions.diagnostics import status_values
from msg_conversions.stamps import make_header, stamp_to_ns
from ros_helpers import spin_until
from ms_ros.core.metrics import misclassification
from ms_ros.core.online import _FIRST_MODEL_WAIT_FRAMES, OnlineSegmenter
from ms_ros.nodes.segmentation_node import PARAMS, SegmentationNode
from test_online import id_switches, make_scene, oracle_factory

RELIABLE = 10


class Harness:
    """The node under test plus a helper node publishing /features and recording every output."""

    def __init__(self, **node_kwargs):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = SegmentationNode(context=self.context, **node_kwargs)
        self.io = rclpy.create_node('segmentation_test_io', context=self.context)
        self.labels, self.poses, self.objects, self.diagnostics = {}, {}, [], []
        self.pub = self.io.create_publisher(PointCloud2, '/features', RELIABLE)
        self.io.create_subscription(PointCloud2, '/segmentation/labels', self._on_labels, RELIABLE)
        self.io.create_subscription(PoseArray, '/segmentation/poses', self._on_poses, RELIABLE)
        self.io.create_subscription(MarkerArray, '/segmentation/objects', self.objects.append, RELIABLE)
        self.io.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, RELIABLE)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.io)

    def _on_labels(self, msg):
        self.labels[stamp_to_ns(msg.header.stamp)] = cloud_to_labels(msg)

    def _on_poses(self, msg):
        self.poses[stamp_to_ns(msg.header.stamp)] = msg

    def spin_until(self, condition, timeout=10.0):
        return spin_until(self.executor, condition, timeout)

    def connect(self):
        assert self.spin_until(lambda: self.pub.get_subscription_count() > 0 and
                               self.node.pub_labels.get_subscription_count() > 0), 'no DDS discovery'

    def publish(self, scene, f, header_stamp=None):
        arr = make_features(scene.ids[f], np.column_stack([scene.u[f], scene.v[f]]), np.full(scene.ids[f].size, 0.5))
        self.pub.publish(features_to_cloud(arr, make_header(header_stamp or scene.stamps[f], 'camera')))

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.io.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def harness_factory():
    made = []

    def factory(**kwargs):
        h = Harness(**kwargs)
        made.append(h)
        return h
    yield factory
    for h in made:
        h.close()


def use_oracle(harness, scene, **kwargs):
    """Swap the node's segmenter for the oracle stand-in (tests the node, not the segmenter)."""
    harness.node.segmenter.close()
    kwargs.setdefault('first_model_fits', 1)
    harness.node.segmenter = OnlineSegmenter(segmenter_factory=oracle_factory(scene), **kwargs)


def feed_flow_controlled(h, scene, frames, in_flight=2, timeout=30.0):
    """Publish as fast as the node keeps up: at most `in_flight` frames ahead of its worker."""
    min_frames = h.node.segmenter.min_frames
    # Frames before the window holds min_frames give no labels.
    n_expected = len(frames) - max(0, min_frames - 1 - h.node.segmenter.window.fill)
    start_labels = len(h.labels)
    done = h.node.frames_done
    deadline = time.monotonic() + timeout
    for i, f in enumerate(frames):
        h.publish(scene, f)
        while h.node.frames_done < done + i + 1 - in_flight and time.monotonic() < deadline:
            h.executor.spin_once(timeout_sec=0.005)
    h.spin_until(lambda: len(h.labels) >= start_labels + n_expected,
                 timeout=max(deadline - time.monotonic(), 1.0))
    return n_expected


def test_labels_every_frame_poses_and_markers(harness_factory):
    # The real `sim` segmenter, in line every 3 frames: fed faster than real time, a background
    # fit would lag by many frames (the 30 Hz test below covers the default background mode).
    scene = make_scene(n_frames=80, seed=5, points=(120, 90, 60), enter=(0, 0, 0), leave=(None, None, None))
    h = harness_factory(parameter_overrides=[Parameter('background_fit', value='off'),
                                             Parameter('run_every', value=3),
                                             Parameter('first_model_fits', value=1)])
    h.connect()
    n_expected = feed_flow_controlled(h, scene, list(range(80)))
    assert len(h.labels) == n_expected
    first = h.node.get_parameter('min_frames').value - 1
    assert set(h.labels) == set(scene.stamps[first:])       # one labels message per frame, input stamps
    errors = []
    results = []
    for f in range(first, 80):
        lab = h.labels[scene.stamps[f]]
        order = np.argsort(scene.ids[f])
        np.testing.assert_array_equal(np.sort(lab['id']), scene.ids[f][order])
        truth = scene.truth[f][np.argsort(scene.ids[f])][np.argsort(np.argsort(lab['id']))]
        errors.append(misclassification(lab['label'], truth))
        results.append((lab['label'].astype(int), lab['id'], truth))
        # Poses: one per object id in the labels message, ascending, with the same stamp.
        assert h.spin_until(lambda: scene.stamps[f] in h.poses, 2.0)
        poses = h.poses[scene.stamps[f]]
        ids = np.unique(lab['label'][lab['label'] >= 0])
        assert len(poses.poses) == ids.size
        q = np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in poses.poses])
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        # Ascending id order: pose k sits at the image centroid of object ids[k] (about 200 px
        # apart). The pose's centroid is that of the tracks it was fitted to, the longest-lived
        # ones over up to pose_history frames: up to ~15 px from that of all the features.
        for k, obj in enumerate(ids):
            centroid = [lab['u'][lab['label'] == obj].mean(), lab['v'][lab['label'] == obj].mean()]
            np.testing.assert_allclose([poses.poses[k].position.x, poses.poses[k].position.y], centroid, atol=40.0)
    assert np.mean(errors) < 0.03, np.mean(errors)
    assert id_switches(results) == 0
    markers = h.objects[-1].markers
    assert markers[0].action == Marker.DELETEALL
    point_ids = sorted(m.id for m in markers[1:] if m.type == Marker.POINTS)
    np.testing.assert_array_equal(point_ids, np.unique(h.labels[scene.stamps[79]]['label'][
        h.labels[scene.stamps[79]]['label'] >= 0]))


def bad_clouds(scene, f):
    """One message per kind of problem: wrong layout, NaN, duplicate ids, empty, repeated stamp."""
    good = make_features(scene.ids[f], np.column_stack([scene.u[f], scene.v[f]]))
    wrong = features_to_cloud(good, make_header(scene.stamps[f] + 1))
    wrong.fields = [PointField(name='id', offset=0, datatype=PointField.UINT32, count=1)]
    nan = good.copy()
    nan['u'][:5] = np.nan
    dup = good.copy()
    dup['id'][1] = dup['id'][0]
    return [wrong,
            features_to_cloud(nan, make_header(scene.stamps[f] + 2)),
            features_to_cloud(dup, make_header(scene.stamps[f] + 3)),
            features_to_cloud(good[:0], make_header(scene.stamps[f] + 4)),
            features_to_cloud(dup, make_header(scene.stamps[f] + 3))]


def test_bad_messages_counted_and_node_keeps_publishing(harness_factory):
    scene = make_scene(n_frames=30, seed=6, points=(60, 60), enter=(0, 0), leave=(None, None))
    h = harness_factory(parameter_overrides=[Parameter('diagnostics_period', value=0.2)])
    use_oracle(h, scene, min_frames=5)
    h.connect()
    feed_flow_controlled(h, scene, list(range(15)))
    n_before = len(h.labels)
    done = h.node.frames_done
    for msg in bad_clouds(scene, 14):
        h.pub.publish(msg)
    # Three reach the segmenter (NaN, duplicate ids, repeated stamp); layout and empty stop at decoding.
    assert h.spin_until(lambda: h.node.frames_done >= done + 3 and len(h.labels) == n_before + 2, 3.0)
    feed_flow_controlled(h, scene, list(range(15, 30)))
    # NaN and duplicate-id frames still give labels (for their good features); later frames too.
    assert len(h.labels) == n_before + 2 + 15
    assert scene.stamps[29] in h.labels
    nan_frame = h.labels[scene.stamps[14] + 2]
    assert nan_frame.size == scene.ids[14].size - 5
    counts = h.node.problems.counts
    assert counts['bad_layout'] == 1 and counts['empty'] == 1
    assert counts['nonfinite'] == 5 and counts['duplicate_id'] == 2 and counts['duplicate_stamp'] == 1
    n_diag = len(h.diagnostics)
    assert h.spin_until(lambda: len(h.diagnostics) > n_diag, 3.0)
    values = status_values(h.diagnostics[-1].status[0])
    assert values['dropped_bad_layout'] == '1' and values['dropped_empty'] == '1'
    assert values['dropped_nonfinite_points'] == '5' and values['dropped_duplicate_stamp'] == '1'
    assert values['window_fill'] == '30' and values['frames_in'] == '35'


def test_bad_parameter_values_are_refused(harness_factory):
    h = harness_factory()
    results = h.node.set_parameters([Parameter('window_frames', value=1)])
    assert not results[0].successful and 'window_frames' in results[0].reason
    results = h.node.set_parameters([Parameter('min_frames', value=50)])
    assert not results[0].successful and 'min_frames' in results[0].reason
    results = h.node.set_parameters([Parameter('method', value='nope')])
    assert not results[0].successful and 'one of' in results[0].reason
    results = h.node.set_parameters([Parameter('segmenter_params', value='{kappa')])
    assert not results[0].successful and 'JSON' in results[0].reason
    results = h.node.set_parameters([Parameter('features_topic', value='/other')])
    assert not results[0].successful                         # read-only
    old = h.node.segmenter
    results = h.node.set_parameters([Parameter('window_frames', value=20)])
    assert results[0].successful and h.node.segmenter is not old and h.node.segmenter.F == 20


def test_qos_from_parameters_and_standard_overrides(harness_factory):
    from rclpy.qos import ReliabilityPolicy
    h = harness_factory()
    assert h.node.sub_features.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert h.node.sub_features.qos_profile.depth == 10
    h2 = harness_factory(parameter_overrides=[
        Parameter('qos_overrides./features.subscription.reliability', value='best_effort'),
        Parameter('features_queue_depth', value=3)])
    assert h2.node.sub_features.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert h2.node.sub_features.qos_profile.depth == 3


def test_topics_are_remappable(harness_factory):
    scene = make_scene(n_frames=12, seed=7, points=(40, 40), enter=(0, 0), leave=(None, None))
    h = harness_factory(cli_args=['--ros-args', '-r', '/features:=/cam/features',
                                  '-p', 'labels_topic:=/seg/labels'])
    use_oracle(h, scene, min_frames=10)
    got = []
    h.pub = h.io.create_publisher(PointCloud2, '/cam/features', RELIABLE)
    h.io.create_subscription(PointCloud2, '/seg/labels', got.append, RELIABLE)
    assert h.spin_until(lambda: h.pub.get_subscription_count() > 0 and
                        h.node.pub_labels.get_subscription_count() > 0)
    for f in range(12):
        h.publish(scene, f)
        assert h.spin_until(lambda: h.node.frames_done == f + 1, 3.0)
    assert h.spin_until(lambda: len(got) == 3, 3.0)
    assert not h.labels                                     # nothing on the default topic


def test_installed_console_script_labels_every_frame_at_30hz(harness_factory):
    """`segmentation_node` with no arguments, fed at camera rate, labels every frame once filled."""
    scene = make_scene(n_frames=75, seed=9, points=(120, 100, 80), enter=(0, 0, 0), leave=(None, None, None))
    script = pathlib.Path(sys.executable).with_name('segmentation_node')
    proc = subprocess.Popen([str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context)
    io = rclpy.create_node('segmentation_rate_check', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(io)
    got = {}
    try:
        pub = io.create_publisher(PointCloud2, '/features', RELIABLE)
        io.create_subscription(PointCloud2, '/segmentation/labels',
                               lambda m: got.setdefault(stamp_to_ns(m.header.stamp), cloud_to_labels(m)), RELIABLE)
        deadline = time.monotonic() + 20.0
        while (pub.get_subscription_count() == 0 or io.count_publishers('/segmentation/labels') == 0) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert pub.get_subscription_count() > 0, 'segmentation_node did not come up'
        frame = 0
        next_time = time.monotonic()
        while frame < 75:
            if time.monotonic() >= next_time:
                arr = make_features(scene.ids[frame], np.column_stack([scene.u[frame], scene.v[frame]]))
                pub.publish(features_to_cloud(arr, make_header(scene.stamps[frame])))
                frame += 1
                next_time += 1 / 30
            executor.spin_once(timeout_sec=max(0.0, min(0.005, next_time - time.monotonic())))
        end = time.monotonic() + 5.0
        first = {p.name: p.default for p in PARAMS}['min_frames'] - 1
        while scene.stamps[74] not in got and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        labelled = sorted(got)
        k0 = list(scene.stamps).index(labelled[0])
        # The first labels wait for two fits agreeing on the number of objects (up to
        # _FIRST_MODEL_WAIT fits, or _FIRST_MODEL_WAIT_FRAMES frames); from then on every frame.
        assert first <= k0 <= first + _FIRST_MODEL_WAIT_FRAMES, (k0, first)
        assert labelled == list(scene.stamps[k0:])
        errors = [misclassification(got[scene.stamps[f]]['label'],
                                    dict(zip(scene.ids[f], scene.truth[f])) and
                                    np.array([dict(zip(scene.ids[f], scene.truth[f]))[i]
                                              for i in got[scene.stamps[f]]['id']]))
                  for f in range(30, 75)]
        assert np.mean(errors) < 0.05, np.mean(errors)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        executor.shutdown()
        io.destroy_node()
        rclpy.try_shutdown(context=context)


def test_debug_image_draws_features_in_object_colours(harness_factory):
    from msg_conversions.image import image_to_numpy, numpy_to_image
    from msg_conversions.markers import object_colour_bgr8
    from sensor_msgs.msg import Image
    scene = make_scene(n_frames=12, seed=10, points=(40, 40), enter=(0, 0), leave=(None, None))
    h = harness_factory(parameter_overrides=[Parameter('publish_image', value=True)])
    use_oracle(h, scene, min_frames=10)
    images = []
    img_pub = h.io.create_publisher(Image, '/camera/image_raw', RELIABLE)
    h.io.create_subscription(Image, '/segmentation/image', images.append, RELIABLE)
    assert h.spin_until(lambda: img_pub.get_subscription_count() > 0 and h.pub.get_subscription_count() > 0
                        and h.node.pub_image.get_subscription_count() > 0)
    for f in range(12):
        img_pub.publish(numpy_to_image(np.zeros((480, 640), np.uint8), 'mono8', make_header(scene.stamps[f])))
        assert h.spin_until(lambda: scene.stamps[f] in h.node._images, 2.0)
        h.publish(scene, f)
        assert h.spin_until(lambda: h.node.frames_done == f + 1, 3.0)
    assert h.spin_until(lambda: len(images) == 3, 3.0)
    last = images[-1]
    assert stamp_to_ns(last.header.stamp) == scene.stamps[11] and last.encoding == 'bgr8'
    pixels = image_to_numpy(last)
    lab = h.labels[scene.stamps[11]]
    for i in range(0, lab.size, 7):
        u, v = int(round(float(lab['u'][i]))), int(round(float(lab['v'][i])))
        if 0 <= u < 640 and 0 <= v < 480:
            # Overlapping dots may hide one another: the pixel shows some object's colour, not black.
            assert tuple(pixels[v, u]) in {object_colour_bgr8(k) for k in np.unique(lab['label'])}


def test_diagnostics_do_not_wait_for_a_frame_in_the_worker(harness_factory):
    # The worker holds the segmenter's lock for a whole frame and takes it again at once; the
    # diagnostics timer runs on the executor, which must not wait there (it held images and
    # features back for up to 600 ms in real-time replays).
    import threading
    h = harness_factory()
    done = threading.Event()
    with h.node._lock:                      # a frame in the worker
        threading.Thread(target=lambda: (h.node.diagnostic_values(), done.set()), daemon=True).start()
        assert done.wait(2.0), 'diagnostics waited for the worker'
    level, message, values = h.node.diagnostic_values()
    assert values['window_fill'] == 0 and values['light_pose_frames'] == 0 and values['dropped_frames_queue'] == 0
