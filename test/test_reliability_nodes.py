"""Hostile streams into the real nodes: each kind of bad input is dropped and counted, logged once,
and the good frames around it are still answered (real rclpy, private Context, deadlines)."""
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2

from msg_conversions.clouds import cloud_to_features, features_to_cloud, make_features
from msg_conversions.diagnostics import status_values
from msg_conversions.image import numpy_to_image
from msg_conversions.stamps import make_header, stamp_to_ns
from ros_helpers import spin_until as _spin_until
from ms_ros.core.metrics import misclassification
from ms_ros.nodes.tracker_node import TrackerNode
from test_online import make_scene
from test_segmentation_node import Harness
from test_tracker_node import _texture

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


class RecordingLogger:
    """Wraps a node logger: forwards every call and keeps (level, text) for the test."""

    def __init__(self, logger):
        self._logger = logger
        self.lines = []

    def __getattr__(self, level):
        def log(text, *a, **k):
            self.lines.append((level, text))
            return getattr(self._logger, level)(text, *a, **k)
        return log

    def count(self, needle):
        return sum(needle in text for _, text in self.lines)




# -- tracker_node -----------------------------------------------------------------------------
class TrackerRig:
    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = TrackerNode(context=self.context, parameter_overrides=[
            Parameter('image_qos', value='reliable'), Parameter('image_queue_depth', value=50),
            Parameter('max_features', value=80), Parameter('min_features', value=60),
            Parameter('diagnostics_period', value=0.1)])
        self.log = RecordingLogger(self.node.get_logger())
        self.node.problems._logger = self.log
        self.node.restarts._logger = self.log
        self.io = rclpy.create_node('reliability_io', context=self.context)
        self.pub = self.io.create_publisher(Image, '/camera/image_raw', RELIABLE)
        self.features, self.diagnostics = [], []
        self.io.create_subscription(PointCloud2, '/features', self.features.append, RELIABLE)
        self.io.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, RELIABLE)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.io)
        assert _spin_until(self.executor, lambda: self.pub.get_subscription_count() > 0
                           and self.io.count_publishers('/features') > 0), 'no DDS discovery'

    def handled(self):
        return self.node.frames + sum(self.node.problems.counts.values())

    def send(self, msg):
        """Publish and wait until the tracker has used or dropped it (no DDS queue overflows)."""
        before = self.handled()
        self.pub.publish(msg)
        assert _spin_until(self.executor, lambda: self.handled() > before), 'image not handled'

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.io.destroy_node()
        self.context.try_shutdown()


@pytest.fixture
def tracker_rig():
    rig = TrackerRig()
    yield rig
    rig.close()


def _image(k, shape=(120, 160), stamp=None, encoding='mono8'):
    return numpy_to_image(_texture(shape, shift=0.5 * k), encoding,
                          make_header(1_000_000_000 + k * 33_000_000 if stamp is None else stamp, 'cam'))


def test_tracker_short_data_and_unknown_encodings_dropped_counted_logged_once(tracker_rig):
    rig = tracker_rig
    good_stamps = []
    for k in range(12):
        img = _image(k)
        good_stamps.append(stamp_to_ns(img.header.stamp))
        rig.send(img)
        short = _image(k, stamp=5 + k)
        short.data = bytes(short.data)[: short.height * short.step - 1 - 7 * k]   # one byte short, or more
        rig.send(short)
        weird = _image(k, stamp=500 + k)
        weird.encoding = ['yuv422_weird', '', 'bayer_rggb99', '8UC7'][k % 4]
        rig.send(weird)
    assert _spin_until(rig.executor, lambda: len(rig.features) == 12)
    assert [stamp_to_ns(m.header.stamp) for m in rig.features] == good_stamps
    assert rig.node.dropped == {'bad_size': 12, 'bad_encoding': 12}
    assert rig.log.count('image dropped') == 2          # one line per kind, not per message
    assert rig.log.count('"bad_size"') == 1 and rig.log.count('"bad_encoding"') == 1
    # Tracks survive the bad frames in between: the last good frame keeps most first ids.
    first, last = cloud_to_features(rig.features[0]), cloud_to_features(rig.features[-1])
    assert np.intersect1d(first['id'], last['id']).size >= 0.7 * first.size

    def diag_counts():
        for d in rig.diagnostics:
            values = status_values(d.status[0])
            if values.get('dropped_bad_size') == '12' and values.get('dropped_bad_encoding') == '12':
                return True
        return False
    assert _spin_until(rig.executor, diag_counts, timeout=3.0)


def test_tracker_size_changes_mid_stream_restart_tracks(tracker_rig):
    rig = tracker_rig
    shapes = [(120, 160)] * 4 + [(240, 320)] * 4 + [(60, 80)] * 4 + [(120, 160)] * 4
    for k, shape in enumerate(shapes):
        rig.send(_image(k, shape))
    assert _spin_until(rig.executor, lambda: len(rig.features) == len(shapes))
    clouds = [cloud_to_features(m) for m in rig.features]
    for arr, (h, w) in zip(clouds, shapes):
        assert arr.size > 10
        assert arr['u'].max() < w and arr['v'].max() < h      # features of the new size
    for k in (4, 8, 12):   # a new size starts new tracks: no id of the frame before goes on
        assert np.intersect1d(clouds[k - 1]['id'], clouds[k]['id']).size == 0
        assert np.intersect1d(clouds[k]['id'], clouds[k + 1]['id']).size >= 0.7 * clouds[k].size
    assert rig.node.restarts.counts['size_change'] == 3 and not rig.node.dropped
    assert rig.log.count('image size changed') == 1


def test_tracker_stamps_backwards_and_duplicate_bursts(tracker_rig):
    rig = tracker_rig
    stamps = []
    for loop in range(3):                  # a looped bag: the stamps start again twice
        for k in range(5):
            rig.send(_image(k))
            stamps.append(1_000_000_000 + k * 33_000_000)
    for _ in range(6):                     # a burst of one stamp repeated
        rig.send(_image(5))
        stamps.append(1_000_000_000 + 5 * 33_000_000)
    assert _spin_until(rig.executor, lambda: len(rig.features) == len(stamps))
    assert [stamp_to_ns(m.header.stamp) for m in rig.features] == stamps   # every input stamp, in order
    clouds = [cloud_to_features(m) for m in rig.features]
    for k in (5, 10):                      # after the jump back: fresh ids, never reused
        assert clouds[k]['id'].min() > clouds[k - 1]['id'].max()
    # The repeated frame is the same image: its tracks go on unchanged.
    np.testing.assert_array_equal(clouds[-1]['id'], clouds[-2]['id'])
    np.testing.assert_allclose(clouds[-1]['u'], clouds[-2]['u'], atol=0.05)
    assert rig.node.restarts.counts['time_jump'] == 2
    assert rig.log.count('stamp went backwards') == 1 and not rig.node.dropped


# -- segmentation_node ------------------------------------------------------------------------
SCENE = dict(n_frames=40, seed=7, points=(60, 50), enter=(0, 0), leave=(None, None))


class SegRig(Harness):
    """Harness of test_segmentation_node with a recording logger and flow-controlled sends."""

    def __init__(self, **kwargs):
        super().__init__(parameter_overrides=[
            Parameter('background_fit', value='off'), Parameter('run_every', value=3),
            Parameter('window_frames', value=15), Parameter('min_frames', value=5),
            Parameter('first_model_fits', value=1),
            Parameter('min_track_frames', value=5), Parameter('diagnostics_period', value=0.2)], **kwargs)
        self.log = RecordingLogger(self.node.get_logger())
        self.node.problems._logger = self.log
        self.connect()

    def send(self, msg):
        """Publish one cloud and wait until the worker is done with it (or it was refused)."""
        before = self.node.frames_done + self.node.problems.counts['bad_layout'] + \
            self.node.problems.counts['empty']
        self.pub.publish(msg)
        assert self.spin_until(lambda: self.node.frames_done + self.node.problems.counts['bad_layout']
                               + self.node.problems.counts['empty'] > before, 10.0), 'cloud not handled'

    def send_frame(self, scene, f, stamp=None, transform=None):
        arr = make_features(scene.ids[f], np.column_stack([scene.u[f], scene.v[f]]),
                            np.full(scene.ids[f].size, 0.5))
        if transform is not None:
            arr = transform(arr)
        stamp = scene.stamps[f] if stamp is None else stamp
        self.send(features_to_cloud(arr, make_header(stamp, 'camera')))
        return stamp

    def wait_labels(self, stamp, timeout=3.0):
        return self.spin_until(lambda: stamp in self.labels, timeout)


@pytest.fixture
def seg_rig():
    rigs = []

    def make(**kwargs):
        rigs.append(SegRig(**kwargs))
        return rigs[-1]
    yield make
    for rig in rigs:
        rig.close()


def _error(scene, f, lab):
    """Misclassification of a labels message of frame f against the scene's truth."""
    truth = dict(zip(scene.ids[f].tolist(), scene.truth[f].tolist()))
    return misclassification(lab['label'], np.array([truth[int(i)] for i in lab['id']]))


def test_segmenter_nan_and_duplicate_ids_every_frame(seg_rig):
    rig = seg_rig()
    scene = make_scene(**SCENE)

    def spoil(arr):
        arr = arr.copy()
        arr['u'][:3] = np.nan
        arr['v'][3] = np.inf
        arr['id'][5] = arr['id'][4]       # one id twice: both copies go
        return arr
    for f in range(20):
        rig.send_frame(scene, f, transform=spoil)
    for f in range(5, 20):               # every frame after the window filled is labelled
        assert rig.wait_labels(scene.stamps[f]), f
        lab = rig.labels[scene.stamps[f]]
        assert lab.size == scene.ids[f].size - 6 and np.isfinite(lab['u']).all()
        assert not np.isin(scene.ids[f][[4, 5]], lab['id']).any()
    # Random points spoiled each frame leave gaps in many tracks: still well segmented.
    assert _error(scene, 19, rig.labels[scene.stamps[19]]) < 0.15
    counts = rig.node.problems.counts
    assert counts['nonfinite'] == 4 * 20 and counts['duplicate_id'] == 2 * 20
    assert rig.log.count('NaN/inf') == 1 and rig.log.count('repeated id') == 1


def test_segmenter_empty_clouds_are_counted_and_skipped(seg_rig):
    rig = seg_rig()
    scene = make_scene(**SCENE)
    empty = make_features(np.zeros(0), np.zeros((0, 2)))
    for f in range(16):
        rig.send_frame(scene, f)
        rig.send(features_to_cloud(empty, make_header(scene.stamps[f] + 1)))
        nan_only = make_features(scene.ids[f][:4], np.full((4, 2), np.nan))
        rig.send(features_to_cloud(nan_only, make_header(scene.stamps[f] + 2)))
    assert rig.wait_labels(scene.stamps[15])
    assert set(rig.labels) == set(scene.stamps[4:16])      # only the good frames, each one
    assert rig.node.problems.counts['empty'] == 2 * 16     # width 0, and no valid feature left
    # Both are the kind "empty": one line for the two.
    assert rig.log.count('empty /features') + rig.log.count('no valid feature') == 1
    assert rig.node.segmenter.window.fill == 15            # the bad ones never entered the window


def test_segmenter_stamps_going_backwards_a_looped_bag(seg_rig):
    rig = seg_rig()
    scene = make_scene(**SCENE)
    for loop in range(3):
        for f in range(12):
            rig.send_frame(scene, f)
        assert rig.wait_labels(scene.stamps[11])
        lab = rig.labels.pop(scene.stamps[11])
        assert _error(scene, 11, lab) < 0.05, loop
        # After each jump back the window restarts: the loop's first frames have no labels.
        assert not any(scene.stamps[f] in rig.labels for f in range(4)), loop
        rig.labels.clear()
    assert rig.node.segmenter.dropped['reset'] == 2 and rig.node.problems.counts['reset'] == 2
    assert rig.log.count('time jumped backwards') == 1


def test_segmenter_burst_of_duplicate_stamps(seg_rig):
    rig = seg_rig()
    scene = make_scene(**SCENE)
    for f in range(10):
        rig.send_frame(scene, f)
        for _ in range(4):                   # the same frame again (a re-sending driver)
            rig.send_frame(scene, f)
    for f in range(10, 14):
        rig.send_frame(scene, f)
    assert rig.wait_labels(scene.stamps[13])
    assert sorted(rig.labels) == scene.stamps[4:14]       # one labels message per distinct frame
    assert rig.node.problems.counts['duplicate_stamp'] == 40
    assert rig.log.count('repeating the previous stamp') == 1
    assert rig.node.segmenter.window.fill == 14


def test_segmenter_ten_thousand_features_in_one_message(seg_rig):
    rig = seg_rig()
    scene = make_scene(**SCENE)
    for f in range(10):
        rig.send_frame(scene, f)
    rng = np.random.default_rng(0)
    n = 10_000
    huge = make_features(np.arange(10**6, 10**6 + n), rng.uniform(0, 640, (n, 2)), np.full(n, 0.5))
    big_stamp = scene.stamps[9] + 1
    t0 = time.monotonic()
    rig.send(features_to_cloud(huge, make_header(big_stamp, 'camera')))
    assert time.monotonic() - t0 < 5.0
    for f in range(10, 20):
        rig.send_frame(scene, f)
    assert rig.wait_labels(scene.stamps[19])
    # The burst frame is answered for all its points; the stream goes on correctly after it.
    assert rig.wait_labels(big_stamp) and rig.labels[big_stamp].size == n
    assert all(scene.stamps[f] in rig.labels for f in range(10, 20))
    assert _error(scene, 19, rig.labels[scene.stamps[19]]) < 0.05
    assert rig.node.problems.counts['internal_error'] == 0


def test_segmenter_sustained_oversize_frames_are_capped_not_lost(seg_rig):
    """Frame after frame of 10,000 features: the segmenter takes max_features, labels the rest -1."""
    rig = seg_rig()
    cap = rig.node.get_parameter('max_features').value
    rng = np.random.default_rng(1)
    n = 10_000
    ids = np.arange(n, dtype=np.uint32)
    base = rng.uniform(0, 640, (n, 2))
    t0 = time.monotonic()
    stamps = []
    for f in range(12):
        uv = base + f * np.array([1.0, 0.5])
        stamps.append(10**9 + f * 33_333_333)
        rig.send(features_to_cloud(make_features(ids, uv, np.full(n, 0.5)), make_header(stamps[-1], 'camera')))
    assert time.monotonic() - t0 < 60.0
    assert rig.wait_labels(stamps[-1])
    lab = rig.labels[stamps[-1]]
    assert lab.size == n                                        # nothing lost
    assert set(lab['id'][lab['label'] == -1].tolist()) >= set(range(cap, n))   # the excess is -1
    assert rig.node.problems.counts['too_many_features'] == 12
    assert rig.log.count('max_features') == 1                   # logged once
    assert rig.node.problems.counts['internal_error'] == 0


def test_segmenter_diagnostics_report_every_kind(seg_rig):
    rig = seg_rig()
    scene = make_scene(**SCENE)
    for f in range(8):
        rig.send_frame(scene, f)
    rig.send_frame(scene, 7)                                                # duplicate stamp
    rig.send_frame(scene, 3)                                                # back in time
    n_diag = len(rig.diagnostics)
    assert rig.spin_until(lambda: len(rig.diagnostics) > n_diag + 1, 3.0)
    values = status_values(rig.diagnostics[-1].status[0])
    assert values['dropped_duplicate_stamp'] == '1' and values['window_resets'] == '1'
    assert values['window_resets_id_restart'] == '0' and values['internal_errors'] == '0'
    assert values['frames_in'] == '10' and values['window_fill'] == '1'
