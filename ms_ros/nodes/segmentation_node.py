"""segmentation_node: /features in; per-feature object labels, per-object poses and markers out, every frame.

A thin shell around ms_ros.core.online.OnlineSegmenter (as camera_calibration's node around its
Calibrator): the subscription only decodes and queues; a worker thread takes frames from a bounded
drop-oldest queue, so when the segmenter is slower than the camera, old frames are dropped (and
counted in /diagnostics) and latency stays flat. By default the segmenter itself lives in a child
process (segmenter_worker: process, ms_ros.core.segmenter_process), so its Python work does not
share a GIL with the executor or with a tracker node in the same process.
"""
import json
import sys
import threading
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import MarkerArray

from msg_conversions.clouds import cloud_to_features, labels_to_cloud, make_labels
from msg_conversions.errors import ConversionError
from msg_conversions.markers import object_colour_bgr8, objects_to_markers
from msg_conversions.poses import poses_to_msg
from msg_conversions.stamps import make_header, stamp_to_ns
from ms_ros.core.online import HIDING_ACCEL_STD, OnlineSegmenter
import ms_ros.core.shape_motion  # noqa: F401  (imported now, not while the first frames queue up)
from ms_ros.core.registry import METHODS, segmenter_class
from ms_ros.core.segmenter_process import SegmenterProcess
from ms_ros.nodes.common import (
    QOS_CHOICES, DiagnosticsPublisher, DropOldestQueue, Param, ProblemLog, RateLatency,
    add_validation, declare_parameters, limit_blas_threads, qos_overrides, qos_profile, run_node)


def _json_object(text):
    try:
        value = json.loads(text or '{}')
    except json.JSONDecodeError as exc:
        return f'not JSON ({exc.msg})'
    return None if isinstance(value, dict) else 'must be a JSON object such as {"kappa": 3}'


PARAMS = (
    Param('features_topic', '/features', 'input feature cloud (sensor_msgs/PointCloud2)', read_only=True),
    Param('labels_topic', '/segmentation/labels', 'output label cloud', read_only=True),
    Param('poses_topic', '/segmentation/poses', 'output poses, one per object id, ascending', read_only=True),
    Param('objects_topic', '/segmentation/objects', 'output markers', read_only=True),
    Param('diagnostics_topic', '/diagnostics', 'diagnostics output', read_only=True),
    Param('image_topic', '/camera/image_raw', 'camera image, subscribed only when publish_image', read_only=True),
    Param('debug_image_topic', '/segmentation/image', 'features drawn in object colours', read_only=True),
    Param('publish_image', False, 'subscribe the image and publish debug_image_topic', read_only=True),
    Param('features_qos', 'reliable', 'QoS of the feature subscription', choices=QOS_CHOICES, read_only=True),
    Param('features_queue_depth', 10, 'keep-last depth of the feature subscription', range=(1, 1000),
          read_only=True),
    Param('image_qos', 'sensor_data', 'QoS of the image subscription', choices=QOS_CHOICES, read_only=True),
    Param('max_features', 3000, 'features per frame the segmenter takes; beyond, the longest-lived are kept',
          range=(10, 1000000), read_only=True),
    Param('queue_size', 5, 'frames waiting for the segmenter; the oldest is dropped beyond this',
          range=(1, 1000), read_only=True),
    Param('startup_timeout', 30.0, 'seconds to wait for the segmenter process to be ready before subscribing',
          range=(0.0, 600.0), read_only=True),
    Param('blas_threads', 1, 'BLAS threads (small matrices: 1 is fastest)', range=(1, 64), read_only=True),
    Param('method', 'sim', 'segmentation method (ms_ros.core.registry)', choices=tuple(METHODS)),
    Param('segmenter_params', '{}', 'JSON object of extra constructor parameters of the method',
          check=_json_object),
    Param('window_frames', 30, 'sliding window length F, frames', range=(3, 1000)),
    Param('run_every', 1, 'run the batch segmenter every k frames; labels in between from the model',
          range=(1, 1000)),
    Param('min_frames', 12, 'frames in the window before labels are published', range=(2, 1000)),
    Param('first_model_fits', 2, 'successive fits that must agree on the number of objects before the first '
          'labels are published (at most 4 fits or 15 frames late; n_objects 0 only), 1 = publish the first fit',
          range=(1, 100)),
    Param('min_track_frames', 8, 'shortest span (frames) of the tracks the segmenter sees', range=(2, 1000)),
    Param('coverage', 0.0, 'fraction of the features in view the segmented span must cover; '
          '0 = by camera model (0.7 affine, 0.8 perspective)', range=(0.0, 1.0)),
    Param('n_objects', 0, 'number of objects, 0 = estimate', range=(0, 100)),
    Param('min_assign_frames', 3, 'frames a new feature needs before the subspace test', range=(2, 1000)),
    Param('assign_threshold', 4.0, 'subspace residual, in noise units, for a new feature to join an object',
          range=(0.0, 1000.0)),
    Param('spatial_neighbours', 5, 'younger features: prior from the labels of their k image neighbours, 0 = off',
          range=(0, 100)),
    Param('young_confidence', 0.5, 'younger features: posterior (neighbours, last motion) needed to take a label',
          range=(0.0, 1.0)),
    Param('reacquire_radius', 6.0, 'younger features: a new one within this many px of where a track lost '
          'in the last reacquire_frames frames would be takes its label as a prior, 0 = off', range=(0.0, 1000.0)),
    Param('reacquire_frames', 6, 'younger features: frames a lost track is remembered for that', range=(1, 1000)),
    Param('reacquire_confidence', 0.9, 'younger features: weight of that prior on the lost track\'s label',
          range=(0.01, 0.99)),
    Param('min_overlap', 3, 'shared features for an object to keep its id', range=(1, 100000)),
    Param('id_memory', 30, 'segmentations an object id is remembered while out of sight', range=(0, 100000)),
    Param('order_gain', 3.0, 'model order: residual cut one more object must give, in units of what '
          'an extra subspace fitted to noise gives', range=(1.0, 1000.0)),
    Param('order_persistence', 5, 'model order: frames a change must be supported before it is made',
          range=(1, 1000)),
    Param('order_noise_floor', 0.3, 'model order: pixel noise assumed at least', range=(0.01, 100.0)),
    Param('order_coherence', 2.0, 'model order: worst group residual allowed, in noise units',
          range=(1.0, 1000.0)),
    Param('order_split_ratio', 3.0, 'model order: a new object must cut its parent group this many times more '
          'than splitting an affine-fitting object would (perspective guard), 0 = off', range=(0.0, 1000.0)),
    Param('order_split_gate', 3.0, 'model order: split gain a group needs to count in that comparison',
          range=(0.0, 1000.0)),
    Param('compute_poses', True, 'estimate per-object rotation and translation'),
    Param('pose_history', 90, 'frames of tracks kept for the poses: objects are fitted over the longest span '
          'half their tracks cover (at most this), <= window_frames = the window only', range=(0, 10000)),
    Param('pose_accel_std', 0.0, 'rad/s^2: angular acceleration the pose filter allows (each rotation is '
          'weighed by what its frame tells about each axis against the motion so far), 0 = off',
          range=(0.0, 1000.0)),
    Param('hiding_accel_std', HIDING_ACCEL_STD, 'rad/s^2: the same pose filter for objects that are hiding only '
          '(most of their features gone from view: behind another, leaving the image), 0 = off; '
          'pose_accel_std > 0 filters every object', range=(0.0, 1000.0)),
    Param('camera_model', 'weak-perspective', 'camera model: orthographic or weak-perspective (affine), or '
          'perspective (close-ups: 4-D subspaces per object, poses as weak perspective)',
          choices=('orthographic', 'weak-perspective', 'perspective')),
    Param('epipolar_check', 'auto', "check each fit's labels on the two-view epipolar geometry (exact under a "
          'pinhole camera): auto = under camera_model perspective only, on, off', choices=('auto', 'on', 'off')),
    Param('background_fit', 'process', 'where the batch segmenter runs while frames are labelled from the last '
          'model: process (no shared GIL), thread, or off (in line, every run_every frames)',
          choices=('process', 'thread', 'off')),
    Param('light_poses_when_behind', True, 'with frames waiting for the segmenter, pose the frame without a '
          'refit (from the cached shapes, or at the recent rate of turn): a few ms instead of 10-45',
          read_only=True),
    Param('segmenter_worker', 'process', 'where the per-frame segmentation runs: process (a child '
          'process, no GIL shared with this process\'s executor or a tracker beside it) or thread',
          choices=('process', 'thread')),
    Param('diagnostics_period', 1.0, 'seconds between /diagnostics messages', range=(0.05, 3600.0),
          read_only=True),
)

# Parameters that rebuild the OnlineSegmenter when changed at runtime.
_SEGMENTER_KEYS = ('method', 'segmenter_params', 'window_frames', 'run_every', 'min_frames', 'first_model_fits',
                   'min_track_frames',
                   'coverage', 'n_objects', 'min_assign_frames', 'assign_threshold', 'spatial_neighbours',
                   'young_confidence', 'reacquire_radius', 'reacquire_frames', 'reacquire_confidence', 'pose_history', 'pose_accel_std', 'hiding_accel_std', 'min_overlap', 'id_memory', 'compute_poses', 'camera_model', 'epipolar_check', 'background_fit',
                   'segmenter_worker',
                   'order_gain', 'order_persistence', 'order_noise_floor', 'order_coherence',
                   'order_split_ratio', 'order_split_gate')


def online_segmenter_kwargs(values):
    """OnlineSegmenter keyword arguments from node parameter values."""
    return dict(
        method=values['method'], F=values['window_frames'], run_every=values['run_every'],
        min_frames=values['min_frames'], first_model_fits=values['first_model_fits'],
        min_track_frames=values['min_track_frames'],
        coverage=values['coverage'], segmenter_params=json.loads(values['segmenter_params'] or '{}'),
        n_objects=values['n_objects'] or None, min_assign_frames=values['min_assign_frames'],
        assign_threshold=values['assign_threshold'], spatial_neighbours=values['spatial_neighbours'],
        young_confidence=values['young_confidence'], reacquire_radius=values['reacquire_radius'],
        reacquire_frames=values['reacquire_frames'],
        reacquire_confidence=values['reacquire_confidence'], pose_history=values['pose_history'],
        pose_accel_std=values['pose_accel_std'], hiding_accel_std=values['hiding_accel_std'],
        min_overlap=values['min_overlap'], id_memory=values['id_memory'],
        order_gain=values['order_gain'], order_persistence=values['order_persistence'],
        order_noise_floor=values['order_noise_floor'], order_coherence=values['order_coherence'],
        order_split_ratio=values['order_split_ratio'], order_split_gate=values['order_split_gate'],
        compute_poses=values['compute_poses'], camera_model=values['camera_model'],
        epipolar_check={'auto': None, 'on': True, 'off': False}[values['epipolar_check']],
        background=values['background_fit'])


def make_online_segmenter(values):
    """OnlineSegmenter (or SegmenterProcess, by segmenter_worker) from node parameter values;
    ValueError / ImportError on a bad combination, at once."""
    segmenter_class(values['method'])        # imports the method now, not at the first frame
    kwargs = online_segmenter_kwargs(values)
    if values['segmenter_worker'] == 'process':
        OnlineSegmenter(**dict(kwargs, background='off'))     # checks the combination here
        return SegmenterProcess(**kwargs)
    return OnlineSegmenter(**kwargs)


class SegmentationNode(Node):
    """Online multibody motion segmentation of the /features stream."""

    def __init__(self, **kwargs):
        super().__init__('segmentation_node', **kwargs)
        p = declare_parameters(self, PARAMS)
        limit_blas_threads(p['blas_threads'])
        self._lock = threading.Lock()            # guards the segmenter against reconfiguration
        try:
            self.segmenter = make_online_segmenter(p)
        except (ValueError, ImportError) as exc:
            raise ValueError(f'bad segmentation parameters: {exc}') from None
        started = time.monotonic()
        if self.segmenter.warm_up(timeout=p['startup_timeout']):
            self.get_logger().debug(f'segmenter ready in {time.monotonic() - started:.2f} s')
        else:
            self.get_logger().warning(f'segmenter not ready after {p["startup_timeout"]} s; '
                                      'the first frames may be dropped')
        add_validation(self, PARAMS, self._reconfigure)
        self.problems = ProblemLog(self.get_logger())
        self.meter = RateLatency()
        self.queue = DropOldestQueue(p['queue_size'])
        self.light_poses_when_behind = p['light_poses_when_behind']
        self.light_frames = 0                    # frames posed without a refit (the worker was behind)
        self._max_features = p['max_features']
        self._images = {}                        # stamp ns -> Image, the last few frames
        self._images_lock = threading.Lock()
        self._last_stats = {}
        self._frames_in = 0
        self.frames_done = 0                     # frames the worker finished, labelled or not

        self.pub_labels = self.create_publisher(PointCloud2, p['labels_topic'], 10,
                                                qos_overriding_options=qos_overrides())
        self.pub_poses = self.create_publisher(PoseArray, p['poses_topic'], 10,
                                               qos_overriding_options=qos_overrides())
        self.pub_objects = self.create_publisher(MarkerArray, p['objects_topic'], 10,
                                                 qos_overriding_options=qos_overrides())
        self.sub_features = self.create_subscription(
            PointCloud2, p['features_topic'], self.on_features,
            qos_profile(p['features_qos'], p['features_queue_depth']), qos_overriding_options=qos_overrides())
        self.pub_image = None
        if p['publish_image']:
            self.pub_image = self.create_publisher(Image, p['debug_image_topic'], 10)
            self.sub_image = self.create_subscription(Image, p['image_topic'], self.on_image,
                                                      qos_profile(p['image_qos'], 5),
                                                      qos_overriding_options=qos_overrides())
        self.diagnostics = DiagnosticsPublisher(self, p['diagnostics_topic'], 'ms_ros: segmentation_node',
                                                self.diagnostic_values, p['diagnostics_period'])
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name='segmentation_worker', daemon=True)
        self._worker.start()

    # -- parameters ------------------------------------------------------------
    def _reconfigure(self, values):
        """Validate a runtime change of the segmentation parameters and apply it; reason when refused."""
        if not any(values[k] != self.get_parameter(k).value for k in _SEGMENTER_KEYS):
            return None
        try:
            segmenter = make_online_segmenter(values)
        except (ValueError, ImportError) as exc:
            return str(exc)
        segmenter.warm_up()
        with self._lock:
            old, self.segmenter = self.segmenter, segmenter
        old.close()
        self.get_logger().info('segmentation parameters changed: window and object ids restart')
        return None

    # -- input -----------------------------------------------------------------
    def on_features(self, msg):
        """Decode and queue; never blocks on the segmenter."""
        received = time.monotonic()
        self._frames_in += 1
        try:
            arr = cloud_to_features(msg)
        except ConversionError as exc:
            self.problems.report('bad_layout', f'/features message with a bad layout: {exc}')
            return
        if arr.size == 0:
            self.problems.report('empty', 'empty /features message')
            return
        if arr.size > self._max_features:
            # Ids grow and are never reused, so the lowest ids are the longest-lived tracks:
            # keeping them keeps the window's trajectories and bounds the segmenter's cost.
            self.problems.report('too_many_features', f'/features message with {arr.size} features, '
                                 f'more than max_features={self._max_features}',
                                 note='kept the longest-lived')
            order = np.argsort(arr['id'], kind='stable')
            arr, excess = arr[order[:self._max_features]], arr[order[self._max_features:]]
        else:
            excess = None
        self.queue.put((stamp_to_ns(msg.header.stamp), msg.header.frame_id, arr, received, excess))

    def on_image(self, msg):
        """Keep the last images by stamp until the labels of their frame are ready."""
        with self._images_lock:
            self._images[stamp_to_ns(msg.header.stamp)] = msg
            while len(self._images) > 30:
                self._images.pop(next(iter(self._images)))

    # -- work ------------------------------------------------------------------
    def _work(self):
        while not self._stop.is_set():
            item = self.queue.get(timeout=0.1)
            if item is not None:
                try:
                    self.process(*item)
                except Exception as exc:    # a bug must not kill the worker silently; keep serving
                    if not self.context.ok():
                        return              # shut down (e.g. SIGTERM) while publishing: not an error
                    self.problems.report('internal_error', f'segmentation failed: {type(exc).__name__}: {exc}',
                                         level='error')
                self.frames_done += 1

    def process(self, stamp, frame_id, arr, received, excess=None):
        """Segment one frame and publish labels, poses, markers (and the debug image).

        excess: features beyond max_features, published with label -1 so none is lost.
        """
        with self._lock:
            seg = self.segmenter
            before = dict(seg.dropped)
            # More frames waiting: this one is posed without a refit, so the worker catches up
            # rather than the queue dropping frames (OnlineSegmenter.process, behind).
            behind = self.light_poses_when_behind and len(self.queue) > 0
            result = seg.process(arr['id'], arr['u'], arr['v'], arr['sigma'], stamp, behind=behind)
            self.light_frames += behind
            after = seg.dropped
        for kind, what in (('nonfinite', 'features with NaN/inf coordinates'),
                           ('duplicate_id', 'features with a repeated id'),
                           ('duplicate_stamp', 'a /features message repeating the previous stamp'),
                           ('empty', 'a /features message with no valid feature'),
                           ('reset', 'time jumped backwards'),
                           ('id_restart', 'feature ids started again (a restarted tracker)')):
            n = after[kind] - before[kind]
            if kind == 'reset':      # an id restart resets the window too; it has its own line
                n -= after['id_restart'] - before['id_restart']
            if n:
                restart = kind in ('reset', 'id_restart')
                self.problems.report(kind, what, n, note='window restarted' if restart else 'dropped')
        if result is None:
            return
        header = make_header(result.stamp, frame_id)
        labels = make_labels(result.ids.astype(np.uint32), np.column_stack([result.u, result.v]), result.labels)
        if excess is not None and excess.size:
            labels = np.concatenate([labels, make_labels(
                excess['id'], np.column_stack([excess['u'], excess['v']]), np.full(excess.size, -1))])
        self.pub_labels.publish(labels_to_cloud(labels, header))
        self.pub_poses.publish(poses_to_msg(result.rotations, result.translations, header))
        points = [np.column_stack([result.u, result.v])[result.labels == k] for k in result.object_ids]
        self.pub_objects.publish(objects_to_markers(result.object_ids, points, header))
        if self.pub_image is not None:
            self._publish_image(result, header)
        self._last_stats = result.stats
        self.meter.add(time.monotonic() - received)

    def _publish_image(self, result, header):
        with self._images_lock:
            msg = self._images.get(result.stamp)
        if msg is None:
            self.problems.report('no_image', 'no image with the stamp of a labelled frame (debug image skipped)')
            return
        # OpenCV loads only when debug images are asked for.
        import cv2
        from msg_conversions.image import image_to_numpy, numpy_to_image
        try:
            img = image_to_numpy(msg)
        except ConversionError as exc:
            self.problems.report('bad_image', f'image not drawable: {exc}')
            return
        if img.ndim == 2 or img.shape[2] == 1:
            img = cv2.cvtColor(np.ascontiguousarray(img.reshape(img.shape[:2])), cv2.COLOR_GRAY2BGR)
        elif msg.encoding.startswith('rgb'):
            img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2BGR)
        else:
            img = img[..., :3].copy()          # the message buffer may be read-only
        if img.dtype != np.uint8:
            img = (img / max(float(img.max()), 1.0) * 255).astype(np.uint8)
        for k in np.unique(result.labels):
            pts = np.round(np.column_stack([result.u, result.v])[result.labels == k]).astype(int)
            colour = object_colour_bgr8(k)
            for x, y in pts:
                cv2.circle(img, (int(x), int(y)), 3, colour, -1)
        self.pub_image.publish(numpy_to_image(img, 'bgr8', header))

    # -- diagnostics -----------------------------------------------------------
    def diagnostic_values(self):
        stats = dict(self._last_stats)
        rate = self.meter.take()
        # Not under self._lock: the worker holds it for a whole frame and takes it again at
        # once, so the executor thread waited here for frames on end while images and
        # features queued up behind it (and were dropped). Reads of ints are atomic.
        seg = self.segmenter
        dropped = seg.dropped
        fill = seg.window.fill
        errors = seg.segmenter_errors
        values = {
            'rate_hz': rate['rate_hz'],
            'latency_ms_mean': rate['latency_ms_mean'],
            'latency_ms_max': rate['latency_ms_max'],
            'frames_in': self._frames_in,
            'frames_out': self.meter.total,
            'window_fill': fill,
            'window_frames': seg.F,
            'rank': stats.get('rank', -1),
            'objects': stats.get('n_objects', 0),
            'features': stats.get('window_features', 0),
            'segment_ms': 1e3 * stats.get('segment_seconds', 0.0),
            'dropped_frames_queue': self.queue.dropped,
            'light_pose_frames': self.light_frames,
            'dropped_bad_layout': self.problems.counts['bad_layout'],
            'dropped_empty': self.problems.counts['empty'] + dropped['empty'],
            'dropped_duplicate_stamp': dropped['duplicate_stamp'],
            'dropped_nonfinite_points': dropped['nonfinite'],
            'dropped_duplicate_id_points': dropped['duplicate_id'],
            'window_resets': dropped['reset'],
            'window_resets_id_restart': dropped['id_restart'],
            'segmenter_errors': errors,
            'internal_errors': self.problems.counts['internal_error'],
        }
        level, message = 0, 'ok'
        if fill < seg.min_frames:
            level, message = 0, f'filling window ({fill}/{seg.min_frames} frames)'
        elif seg.confirming_first_model:
            level, message = 0, (f'confirming the first model ({seg.first_model_fits} fits to agree on '
                                 'the object count)')
        if self.queue.dropped or errors:
            level, message = 1, f'{self.queue.dropped} frames dropped (segmenter slower than input), ' \
                                f'{errors} segmenter errors'
        if self.problems.counts['internal_error']:
            level, message = 2, 'internal errors, see log'
        return level, message, values

    def destroy_node(self):
        self._stop.set()
        self.queue.close()
        if self._worker.is_alive():
            self._worker.join(timeout=5.0)
        self.segmenter.close()
        return super().destroy_node()


def main(args=None):
    return run_node('segmentation_node', SegmentationNode, args)


if __name__ == '__main__':
    sys.exit(main())
