"""A node restarted mid-stream: the other one recovers by itself, labels come again within one window."""

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, PointCloud2

from msg_conversions.clouds import cloud_to_features, cloud_to_labels
from msg_conversions.image import image_to_numpy
from msg_conversions.stamps import stamp_to_ns
from ros_helpers import spin_until
from ms_ros.bagio.reader import open_bag
from ms_ros.core.metrics import misclassification
from ms_ros.core.online import OnlineSegmenter
from ms_ros.core.window import SlidingWindow
from ms_ros.nodes.segmentation_node import SegmentationNode
from ms_ros.nodes.tracker_node import TrackerNode
from test_online import make_scene

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
WINDOW = 15
SEG_PARAMS = [Parameter('background_fit', value='off'), Parameter('run_every', value=3),
              Parameter('window_frames', value=WINDOW), Parameter('min_frames', value=6),
              Parameter('first_model_fits', value=1),
              Parameter('min_track_frames', value=6)]


# -- the window alone -------------------------------------------------------------------------
def restarted_ids(scene, at, seed=0):
    """The scene's ids as a tracker restarted at frame `at` hands them out: from 0, in a new order."""
    mapping, next_id, out = {}, 0, []
    rng = np.random.default_rng(seed)
    for f, ids in enumerate(scene.ids):
        if f < at:
            out.append(ids)
            continue
        new = [int(i) for i in ids if int(i) not in mapping]
        if f == at:
            new = [int(i) for i in rng.permutation(new)]
        for i in new:
            mapping[i], next_id = next_id, next_id + 1
        out.append(np.array([mapping[int(i)] for i in ids]))
    return out


def test_restarted_tracker_ids_reset_the_window_and_no_wrong_labels_follow():
    scene = make_scene(n_frames=80, seed=2, points=(80, 60), enter=(0, 0), leave=(None, None))
    ids = restarted_ids(scene, 40)
    assert np.intersect1d(ids[39], ids[40]).size > 50          # many ids now name other points
    seg = OnlineSegmenter(background='off', run_every=1, F=30, min_frames=10, first_model_fits=1)
    errors = {}
    try:
        for f in range(80):
            out = seg.process(ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
            if out is not None:
                truth = dict(zip(ids[f].tolist(), scene.truth[f].tolist()))
                errors[f] = misclassification(out.labels, np.array([truth[int(i)] for i in out.ids]))
    finally:
        seg.close()
    assert seg.dropped['id_restart'] == 1 and seg.dropped['reset'] == 1
    # Silent while the new window fills (no labels mixing two trackers' points), then right
    # again well within one window of the restart.
    assert not any(f in errors for f in range(40, 49))
    assert all(f in errors for f in range(49, 80))
    assert max(errors[f] for f in range(49, 80)) < 0.05
    assert max(errors[f] for f in range(20, 40)) < 0.05


def test_normal_streams_and_one_frame_glitches_do_not_look_like_restarts():
    # Objects entering and leaving, 1 % of tracks replaced per frame: never a restart.
    scene = make_scene(n_frames=120, seed=4, points=(80, 60, 50), enter=(0, 0, 40), leave=(None, 90, None))
    win = SlidingWindow(F=30)
    for f in range(120):
        win.push(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
    assert win.dropped['id_restart'] == 0 and win.dropped['reset'] == 0
    # One frame of entirely foreign (higher) ids, then the stream goes on: tracks come back
    # where they were, which is no restart either.
    win.push(np.arange(10**6, 10**6 + 500), np.zeros(500), np.zeros(500), None, scene.stamps[-1] + 1)
    win.push(scene.ids[-1], scene.u[-1], scene.v[-1], None, scene.stamps[-1] + 2)
    assert win.dropped['id_restart'] == 0 and win.fill == 30
    # A tracker that starts again from 0 elsewhere in the image: a restart.
    n = scene.ids[-1].size
    win.push(np.arange(n), scene.u[-1][::-1], scene.v[-1][::-1], None, scene.stamps[-1] + 3)
    assert win.dropped['id_restart'] == 1 and win.fill == 1


def test_frames_skipped_under_load_are_motion_not_a_restart():
    # 200 points moving 4 px a frame; the segmenter falls behind and misses 7 frames: the
    # points come back 32 px on, beyond the 20 px a frame allows, but 8 periods later.
    rng = np.random.default_rng(3)
    ids, u0, v0 = np.arange(200), rng.uniform(50, 400, 200), rng.uniform(50, 400, 200)
    period = 33_333_333
    win = SlidingWindow(F=30)
    for f in list(range(10)) + [17]:
        win.push(ids, u0 + 4.0 * f, v0, None, (f + 1) * period)
    assert win.dropped['id_restart'] == 0 and win.fill == 11
    # The same gap with the ids handed out again to other points is still a restart.
    win.push(ids, rng.permutation(u0) + 72.0, rng.permutation(v0), None, 26 * period)
    assert win.dropped['id_restart'] == 1 and win.fill == 1


# -- real nodes -------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def bag_frames(repo_root):
    """Images and true masks of the bundled two_bodies bag, in stamp order."""
    frames = {}
    with open_bag(repo_root / 'bags' / 'two_bodies') as reader:
        for topic, _, _, raw in reader.messages(topics={'/camera/image_raw', '/ground_truth/mask'}):
            msg = deserialize_message(raw, Image)
            frames.setdefault(stamp_to_ns(msg.header.stamp), {})[topic] = msg
    return [frames[s] for s in sorted(frames)]


class Pipeline:
    """Tracker and segmenter on one executor in a private context; either can be restarted."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.tracker = self.segmenter = None
        self.start_tracker()
        self.start_segmenter()
        self.io = rclpy.create_node('restart_io', context=self.context)
        self.pub = self.io.create_publisher(Image, '/camera/image_raw', RELIABLE)
        self.labels, self.features = {}, {}
        self.io.create_subscription(PointCloud2, '/segmentation/labels', self._on_labels, RELIABLE)
        self.io.create_subscription(PointCloud2, '/features', self._on_features, RELIABLE)
        self.executor.add_node(self.io)

    def _on_labels(self, msg):
        self.labels[stamp_to_ns(msg.header.stamp)] = cloud_to_labels(msg)

    def _on_features(self, msg):
        self.features[stamp_to_ns(msg.header.stamp)] = cloud_to_features(msg)

    def start_tracker(self):
        self.tracker = TrackerNode(context=self.context, parameter_overrides=[
            Parameter('image_qos', value='reliable'), Parameter('image_queue_depth', value=50),
            Parameter('max_features', value=200), Parameter('min_features', value=150)])
        self.executor.add_node(self.tracker)

    def start_segmenter(self):
        self.segmenter = SegmentationNode(context=self.context, parameter_overrides=SEG_PARAMS)
        self.executor.add_node(self.segmenter)

    def stop(self, node):
        self.executor.remove_node(node)
        node.destroy_node()

    def spin_until(self, cond, timeout=5.0):
        return spin_until(self.executor, cond, timeout, step=0.005)

    def connected(self):
        return self.spin_until(lambda: self.pub.get_subscription_count() > 0
                               and self.tracker.features_pub.get_subscription_count() >= 2
                               and self.segmenter.pub_labels.get_subscription_count() > 0)

    def play(self, frame, wait_segmenter=True):
        """One image in; wait for its features and, when asked, for the segmenter to finish it."""
        img = frame['/camera/image_raw']
        stamp = stamp_to_ns(img.header.stamp)
        done = self.segmenter.frames_done
        self.pub.publish(img)
        assert self.spin_until(lambda: stamp in self.features), 'no features'
        if wait_segmenter:
            assert self.spin_until(lambda: self.segmenter.frames_done > done, 10.0), 'segmenter stuck'
        self.spin_until(lambda: False, 0.01)     # labels on their way
        return stamp

    def close(self):
        self.executor.shutdown()
        for node in (self.tracker, self.segmenter, self.io):
            node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture
def pipeline():
    p = Pipeline()
    yield p
    p.close()


def _mask_error(lab, frame):
    mask = image_to_numpy(frame['/ground_truth/mask'])
    truth = mask[np.clip(np.round(lab['v']).astype(int), 0, mask.shape[0] - 1),
                 np.clip(np.round(lab['u']).astype(int), 0, mask.shape[1] - 1)]
    on_object = truth != 255
    return misclassification(lab['label'][on_object], truth[on_object])


def cold_start_errors(bag_frames, start):
    """Label errors of a fresh tracker and segmenter fed the bag from frame `start` on."""
    p = Pipeline()
    try:
        assert p.connected(), 'no DDS discovery'
        stamps = [p.play(f) for f in bag_frames[start:]]
        return [_mask_error(p.labels[s], bag_frames[start + k]) for k, s in enumerate(stamps) if s in p.labels]
    finally:
        p.close()


@pytest.fixture(scope='module')
def uninterrupted(bag_frames):
    """Label error of every frame (None where unlabelled) of a pipeline that never restarts."""
    p = Pipeline()
    try:
        assert p.connected(), 'no DDS discovery'
        stamps = [p.play(f) for f in bag_frames]
        return [_mask_error(p.labels[s], f) if s in p.labels else None for s, f in zip(stamps, bag_frames)]
    finally:
        p.close()


def _as_good_as_controls(errors, start, uninterrupted, bag_frames):
    """Recovered: no worse than a pipeline started cold there, or than one never restarted."""
    cold = cold_start_errors(bag_frames, start)
    steady = [e for e in uninterrupted[start:] if e is not None]
    assert len(cold) == len(errors)
    bound = max(np.mean(cold), np.mean(steady)) + 0.05
    # A window mixing two trackers' points, or a stale model, scores 0.4-0.5 here.
    assert np.mean(errors) <= bound and np.mean(errors) < 0.3, (errors, cold, steady)


def test_tracker_restarted_mid_stream(pipeline, bag_frames, uninterrupted):
    p = pipeline
    assert p.connected(), 'no DDS discovery'
    stamps = [p.play(f) for f in bag_frames[:25]]
    old_ids = p.features[stamps[-1]]['id']
    p.stop(p.tracker)                              # the tracker process dies ...
    p.start_tracker()                              # ... and comes back: ids from 0 again
    assert p.connected(), 'restarted tracker not discovered'
    stamps = [p.play(f) for f in bag_frames[25:]]
    new_ids = p.features[stamps[0]]['id']
    assert new_ids.min() == 0 and np.intersect1d(old_ids, new_ids).size > 0.3 * new_ids.size
    # The segmenter noticed by itself and restarted its window, once.
    assert p.segmenter.segmenter.dropped['id_restart'] == 1
    assert p.segmenter.problems.counts['id_restart'] == 1
    labelled = [k for k, s in enumerate(stamps) if s in p.labels]
    assert labelled and labelled[0] < WINDOW                      # labels again within one window
    assert labelled == list(range(labelled[0], len(stamps)))      # and for every frame after
    errors = [_mask_error(p.labels[stamps[k]], bag_frames[25 + k]) for k in labelled]
    _as_good_as_controls(errors, 25, uninterrupted, bag_frames)


def test_segmenter_restarted_mid_stream(pipeline, bag_frames, uninterrupted):
    p = pipeline
    assert p.connected(), 'no DDS discovery'
    stamps = [p.play(f) for f in bag_frames[:25]]
    assert stamps[-1] in p.labels
    p.stop(p.segmenter)
    # The tracker goes on alone (nobody waits for a segmenter), then a new segmenter appears.
    gone = [p.play(f, wait_segmenter=False) for f in bag_frames[25:30]]
    p.start_segmenter()
    rest = [p.play(f) for f in bag_frames[30:]]
    assert not any(s in p.labels for s in gone)
    assert p.tracker.frames == 60 and not p.tracker.dropped
    labelled = [k for k, s in enumerate(rest) if s in p.labels]
    # Whatever discovery took, labels come within one window of the new segmenter's start.
    assert labelled and labelled[0] < WINDOW and labelled == list(range(labelled[0], len(rest)))
    errors = [_mask_error(p.labels[rest[k]], bag_frames[30 + k]) for k in labelled]
    _as_good_as_controls(errors, 30, uninterrupted, bag_frames)
