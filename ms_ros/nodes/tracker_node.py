"""tracker_node: camera images in, one /features PointCloud2 per frame out (KLT, see tracking/klt.py)."""
import sys
import time

import cv2
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2

from msg_conversions.clouds import features_to_cloud
from msg_conversions.errors import ConversionError
from msg_conversions.image import (
    compressed_to_numpy, image_to_numpy, numpy_to_image, to_gray8)
from msg_conversions.markers import object_colour_bgr8
from msg_conversions.stamps import stamp_to_ns
from ms_ros.nodes.common import (
    QOS_CHOICES, DiagnosticsPublisher, Param, ProblemLog, RateLatency, add_validation,
    declare_parameters, qos_overrides, qos_profile, run_node)
from ms_ros.tracking.klt import KLTTracker


def _odd(value):
    return None if value % 2 else 'must be odd'


def _odd_or_zero(value):
    return None if value == 0 or value % 2 else 'must be odd, or 0'


PARAMS = (
    Param('image_topic', '/camera/image_raw', 'image input (raw Image, or CompressedImage)',
          read_only=True),
    Param('compressed', False, 'subscribe sensor_msgs/CompressedImage (also when image_topic '
          'ends in /compressed)', read_only=True),
    Param('camera_info_topic', '/camera/camera_info', 'optional CameraInfo ("" = none)',
          read_only=True),
    Param('features_topic', '/features', 'output PointCloud2 (id, u, v, sigma)', read_only=True),
    Param('image_qos', 'sensor_data', 'QoS of the image subscription', choices=QOS_CHOICES,
          read_only=True),
    Param('image_queue_depth', 1, 'image subscription depth; 1 keeps only the newest frame',
          range=(1, 1000), read_only=True),
    Param('publish_debug_image', False, 'publish the frame with its tracks drawn', read_only=True),
    Param('debug_image_topic', '/tracker/image', 'debug image output (bgr8)', read_only=True),
    Param('diagnostics_period', 1.0, 'seconds between /diagnostics messages', range=(0.05, 3600.0),
          read_only=True),
    Param('opencv_threads', 1, 'OpenCV worker threads of this process (1: a second thread costs '
          'more CPU than it saves on a busy 2-core machine)', range=(1, 64), read_only=True),
    # KLT (ms_ros/tracking/klt.py); these may change at runtime.
    Param('max_features', 300, 'features kept per frame', range=(1, 100000)),
    Param('min_features', 285, 're-detect corners when fewer tracks survive', range=(0, 100000)),
    Param('quality_level', 0.01, 'Shi-Tomasi corner quality relative to the best', range=(1e-6, 1.0)),
    Param('min_distance', 8.0, 'pixels between features', range=(0.0, 1000.0)),
    Param('block_size', 7, 'corner detector window (pixels)', range=(3, 31), check=_odd),
    Param('win_size', 15, 'Lucas-Kanade window (pixels); a small one stays on one surface',
          range=(5, 101), check=_odd),
    Param('max_level', 3, 'pyramid levels above the image', range=(0, 8)),
    Param('fb_threshold', 1.0, 'forward-backward error above which a track is dropped (pixels)',
          range=(0.01, 100.0)),
    Param('sigma_floor', 0.1, 'smallest per-feature noise estimate (pixels)', range=(0.0, 100.0)),
    Param('ncc_threshold', 0.8, 'drop a track whose patch correlates less than this with its '
          'last verified appearance (0 = off)', range=(0.0, 1.0)),
    Param('ncc_patch', 11, 'side of the appearance patch (pixels)', range=(3, 51), check=_odd),
    Param('ncc_refresh', 10, 'frames between renewals of a track\'s verified appearance',
          range=(1, 1000)),
    Param('merge_distance', 0.0, 'drop both of two tracks closer than this (pixels, 0 = off)',
          range=(0.0, 100.0)),
    Param('retry_win_size', 7, 'Lucas-Kanade window of a second try for tracks that fail the appearance '
          'check (pixels, 0 = off)', range=(0, 101), check=_odd_or_zero),
    Param('affine_patch', 15, 'side of the first-appearance template each track is aligned to under an '
          'affine warp every frame, against drift (pixels, 0 = off)', range=(0, 51), check=_odd_or_zero),
    Param('affine_ncc', 0.85, 'correlation an affine alignment must reach to move the track', range=(0.0, 1.0)),
    Param('affine_max_shift', 1.0, 'largest move (pixels) an affine alignment may make from the LK position',
          range=(0.0, 100.0)),
    Param('affine_every', 2, 'each track is aligned every this many frames (in turn, by id)', range=(1, 1000)),
    Param('affine_retire', 3.0, 'retire a track whose affine alignment to its first appearance is this '
          'many times less alike (1 - correlation) than its best: its patch straddles two surfaces '
          '(0 = off)', range=(0.0, 1000.0)),
    Param('affine_retire_after', 3, 'alignments in a row that must fail the affine_retire test before the '
          'track is retired', range=(1, 1000)),
)
_KLT_PARAMS = ('max_features', 'min_features', 'quality_level', 'min_distance', 'block_size',
               'win_size', 'max_level', 'fb_threshold', 'sigma_floor', 'ncc_threshold', 'ncc_patch',
               'ncc_refresh', 'merge_distance', 'retry_win_size', 'affine_patch', 'affine_ncc',
               'affine_max_shift', 'affine_every', 'affine_retire', 'affine_retire_after')


def _check_combination(values):
    """Reason why a complete parameter set is inconsistent, or None."""
    if values['min_features'] > values['max_features']:
        return (f"min_features ({values['min_features']}) exceeds max_features "
                f"({values['max_features']})")
    return None


class TrackerNode(Node):
    """Adapts camera messages to KLTTracker and publishes its features with the image's header."""

    def __init__(self, node_name='tracker_node', **kwargs):
        super().__init__(node_name, **kwargs)
        p = declare_parameters(self, PARAMS)
        problem = _check_combination(p)
        if problem:
            raise ValueError(f'bad parameter: {problem}')
        # Process-wide. With OpenCV's default of one thread per core the tracker took 25 ms of
        # CPU a frame for 13.5 ms of wall time (16 ms with one thread, occlusion 42): on two cores
        # shared with the segmenter that extra CPU is what made image replays fall behind.
        cv2.setNumThreads(p['opencv_threads'])
        self.tracker = KLTTracker(**{k: p[k] for k in _KLT_PARAMS})
        add_validation(self, PARAMS, self._reconfigure)
        self.problems = ProblemLog(self.get_logger())
        # Not drops: the frame is used, but every track starts again (logged once per kind).
        self.restarts = ProblemLog(self.get_logger())
        self.meter = RateLatency()
        self.frames = 0
        self._last_stamp_ns = None
        self._last_shape = None

        topic = p['image_topic']
        self.compressed = bool(p['compressed']) or topic.rstrip('/').endswith('/compressed')
        self.image_sub = self.create_subscription(
            CompressedImage if self.compressed else Image, topic,
            self._on_compressed if self.compressed else self._on_image,
            qos_profile(p['image_qos'], p['image_queue_depth']),
            qos_overriding_options=qos_overrides())
        self.camera_info = None
        if p['camera_info_topic']:
            # Best effort matches every publisher; only the latest intrinsics matter.
            self.create_subscription(CameraInfo, p['camera_info_topic'], self._on_camera_info,
                                     QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.features_pub = self.create_publisher(PointCloud2, p['features_topic'], 10,
                                                  qos_overriding_options=qos_overrides())
        self.debug_pub = (self.create_publisher(Image, p['debug_image_topic'], 2)
                          if p['publish_debug_image'] else None)
        self.diagnostics = DiagnosticsPublisher(self, '/diagnostics', f'ms_ros: {self.get_name()}',
                                                self.diagnostic_values, p['diagnostics_period'])

    @property
    def dropped(self):
        """{problem kind: images dropped}"""
        return {k: v for k, v in self.problems.counts.items() if v}

    def _reconfigure(self, values):
        problem = _check_combination(values)
        if problem:
            return problem
        for name in _KLT_PARAMS:
            setattr(self.tracker, name, type(getattr(self.tracker, name))(values[name]))
        return None

    # -- input ------------------------------------------------------------------------------
    def _drop(self, kind, detail):
        self.problems.report(kind, f'image dropped: {detail}')

    def _on_camera_info(self, msg):
        self.camera_info = msg

    def _on_image(self, msg):
        t0 = time.perf_counter()
        try:
            arr = image_to_numpy(msg)
            gray = to_gray8(arr, msg.encoding)
        except ConversionError as err:
            kind = 'bad_encoding' if 'encoding' in str(err) else 'bad_size'
            self._drop(kind, err)
            return
        self._process(msg.header, gray, t0)

    def _on_compressed(self, msg):
        t0 = time.perf_counter()
        try:
            arr, encoding = compressed_to_numpy(msg)
            gray = to_gray8(arr, encoding)
        except ConversionError as err:
            self._drop('undecodable', err)
            return
        self._process(msg.header, gray, t0)

    def _process(self, header, gray, t0):
        stamp = stamp_to_ns(header.stamp)
        if self._last_stamp_ns is not None and stamp < self._last_stamp_ns:
            # Time jumped back (bag loop, replay restart): old tracks mean nothing now.
            self.tracker.reset()
            self.restarts.report('time_jump', 'image stamp went backwards', level='info',
                                 note='tracks restarted')
        if self._last_shape is not None and gray.shape != self._last_shape:
            # KLTTracker restarts by itself on a new size; say so once.
            self.restarts.report('size_change', f'image size changed from {self._last_shape[1]}x'
                                 f'{self._last_shape[0]} to {gray.shape[1]}x{gray.shape[0]}',
                                 level='info', note='tracks restarted')
        self._last_stamp_ns = stamp
        self._last_shape = gray.shape
        feats = self.tracker.step(gray)
        self.features_pub.publish(features_to_cloud(feats, header))
        if self.debug_pub is not None:
            self.debug_pub.publish(self._debug_image(gray, feats, header))
        self.frames += 1
        self.meter.add(time.perf_counter() - t0)

    def _debug_image(self, gray, feats, header):
        img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
        for f in feats:
            colour = tuple(int(c) for c in object_colour_bgr8(int(f['id']) % 64))
            cv2.circle(img, (int(round(f['u'])), int(round(f['v']))), 2, colour, -1)
        return numpy_to_image(img, 'bgr8', header)

    def diagnostic_values(self):
        values = self.meter.take()
        n_dropped = sum(self.problems.counts.values())
        values.update({'frames': self.frames, 'features': self.tracker.n_features,
                       'dropped_input': n_dropped})
        values.update({f'dropped_{k}': v for k, v in sorted(self.problems.counts.items())})
        values.update({f'restarts_{k}': v for k, v in sorted(self.restarts.counts.items())})
        if n_dropped:
            return 1, f'{n_dropped} images dropped (see dropped_*)', values
        return 0, 'tracking', values


def main(args=None):
    return run_node('tracker_node', TrackerNode, args)


if __name__ == '__main__':
    sys.exit(main())
