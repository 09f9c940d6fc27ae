"""tracker_node over real DDS: one /features cloud per image, with the image's header."""

import cv2
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from msg_conversions.clouds import cloud_to_features
from msg_conversions.diagnostics import status_values
from msg_conversions.image import numpy_to_compressed, numpy_to_image
from msg_conversions.stamps import make_header, stamp_to_ns
from ros_helpers import spin_until as _spin_until
from ms_ros.nodes.tracker_node import TrackerNode

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)




def _texture(shape=(120, 160), shift=0.0):
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.random((shape[0], shape[1] + 20)).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    m = np.float32([[1, 0, -shift], [0, 1, 0]])
    return cv2.warpAffine(tex, m, (shape[1], shape[0])).astype(np.uint8)


def _setup(ctx, compressed=False, extra=()):
    params = [Parameter('image_qos', value='reliable'), Parameter('image_queue_depth', value=10),
              Parameter('max_features', value=80), Parameter('min_features', value=60),
              Parameter('diagnostics_period', value=0.1), *extra]
    if compressed:
        params.append(Parameter('image_topic', value='/camera/image_raw/compressed'))
    tracker = TrackerNode(context=ctx, parameter_overrides=params)
    io = rclpy.create_node('io', context=ctx)
    pub = io.create_publisher(CompressedImage if compressed else Image,
                              '/camera/image_raw' + ('/compressed' if compressed else ''), RELIABLE)
    got, diags = [], []
    io.create_subscription(PointCloud2, '/features', got.append, RELIABLE)
    io.create_subscription(DiagnosticArray, '/diagnostics', diags.append, RELIABLE)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(tracker)
    ex.add_node(io)
    assert _spin_until(ex, lambda: pub.get_subscription_count() >= 1
                       and io.count_publishers('/features') >= 1)
    return tracker, pub, got, diags, ex


def _colour(gray, encoding):
    if encoding == 'mono8':
        return gray
    if encoding == 'mono16':
        return gray.astype(np.uint16) * 257
    return np.repeat(gray[:, :, None], 4 if encoding.endswith('a8') else 3, axis=2)


def test_features_carry_the_image_header_for_every_encoding(ctx):
    tracker, pub, got, diags, ex = _setup(ctx)
    encodings = ['mono8', 'rgb8', 'bgr8', 'mono16', 'rgba8', 'bgra8']
    sent = []
    for k, enc in enumerate(encodings):
        header = make_header(1_700_000_000_000_000_000 + k * 33_000_000, frame_id='cam_optical')
        pub.publish(numpy_to_image(_colour(_texture(shift=0.7 * k), enc), enc, header))
        sent.append(stamp_to_ns(header.stamp))
        assert _spin_until(ex, lambda: len(got) == k + 1), f'no features for {enc}'
    assert [stamp_to_ns(m.header.stamp) for m in got] == sent
    assert all(m.header.frame_id == 'cam_optical' for m in got)
    first, last = cloud_to_features(got[0]), cloud_to_features(got[-1])
    assert first.size >= 40
    # Grey levels are identical in every encoding, so the same corners are tracked with their ids.
    common, i0, i1 = np.intersect1d(first['id'], last['id'], return_indices=True)
    assert common.size >= 0.7 * first.size
    du = last['u'][i1] - first['u'][i0]
    assert abs(np.median(du) + 0.7 * (len(encodings) - 1)) < 0.3  # texture moves left
    for node in (tracker,):
        ex.remove_node(node)
        node.destroy_node()


def test_compressed_input(ctx):
    tracker, pub, got, _, ex = _setup(ctx, compressed=True)
    for k in range(3):
        header = make_header(10_000 + k, frame_id='c')
        pub.publish(numpy_to_compressed(_texture(shift=k), fmt='png', header=header,
                                        encoding='mono8'))
    assert _spin_until(ex, lambda: len(got) == 3)
    assert [stamp_to_ns(m.header.stamp) for m in got] == [10_000, 10_001, 10_002]
    assert tracker.frames == 3 and not tracker.dropped


def test_bad_images_are_dropped_and_counted(ctx):
    tracker, pub, got, diags, ex = _setup(ctx)
    good = numpy_to_image(_texture(), 'mono8', make_header(5))
    short = numpy_to_image(_texture(), 'mono8', make_header(6))
    short.data = bytes(short.data)[: len(short.data) // 2]
    unknown = numpy_to_image(_texture(), 'mono8', make_header(7))
    unknown.encoding = 'yuv422_weird'
    for msg in (short, unknown, short, good):
        pub.publish(msg)
    assert _spin_until(ex, lambda: len(got) == 1)
    assert stamp_to_ns(got[0].header.stamp) == 5
    assert tracker.dropped == {'bad_size': 2, 'bad_encoding': 1}

    def counted():
        for d in diags:
            for s in d.status:
                if status_values(s).get('dropped_input') == '3':
                    return True
        return False
    assert _spin_until(ex, counted, timeout=3.0)


def test_invalid_parameters_are_rejected(ctx):
    with pytest.raises(ValueError, match='min_features'):
        TrackerNode(context=ctx, parameter_overrides=[Parameter('max_features', value=10),
                                                      Parameter('min_features', value=20)])
    node = TrackerNode(context=ctx, node_name='t2')
    result = node.set_parameters([Parameter('win_size', value=20)])[0]
    assert not result.successful and 'odd' in result.reason
    result = node.set_parameters([Parameter('min_features', value=400)])[0]
    assert not result.successful and 'exceeds max_features' in result.reason
    assert node.set_parameters([Parameter('fb_threshold', value=2.0)])[0].successful
    assert node.tracker.fb_threshold == 2.0
    assert not node.set_parameters([Parameter('max_level', value=50)])[0].successful  # range
    node.destroy_node()


def test_opencv_threads_sets_the_process_pool(ctx):
    before = cv2.getNumThreads()
    try:
        node = TrackerNode(context=ctx, node_name='t3', parameter_overrides=[
            Parameter('opencv_threads', value=2)])
        assert cv2.getNumThreads() == 2
        node.destroy_node()
        node = TrackerNode(context=ctx, node_name='t4')
        assert cv2.getNumThreads() == 1          # the default
        assert not node.set_parameters([Parameter('opencv_threads', value=3)])[0].successful  # read-only
        node.destroy_node()
    finally:
        cv2.setNumThreads(before)


def test_config_file_holds_the_defaults_and_loads(repo_root):
    import yaml
    path = repo_root / 'config' / 'tracker_node.yaml'
    params = yaml.safe_load(path.read_text())['tracker_node']['ros__parameters']
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path),
                                      '-p', 'tracker_node:max_features:=500'])
    try:
        node = TrackerNode(context=context)
        for name, value in params.items():
            expected = 500 if name == 'max_features' else value
            assert node.get_parameter(name).value == expected, name
        assert node.tracker.max_features == 500
        node.destroy_node()
    finally:
        context.try_shutdown()


def test_debug_image_shows_the_tracks(ctx):
    tracker, pub, got, _, ex = _setup(ctx, extra=[Parameter('publish_debug_image', value=True)])
    io = rclpy.create_node('debug_listener', context=ctx)
    debug = []
    io.create_subscription(Image, '/tracker/image', debug.append, RELIABLE)
    ex.add_node(io)
    assert _spin_until(ex, lambda: tracker.debug_pub.get_subscription_count() >= 1)
    header = make_header(42, frame_id='cam')
    pub.publish(numpy_to_image(_texture(), 'mono8', header))
    assert _spin_until(ex, lambda: len(debug) == 1 and len(got) == 1)
    img = debug[0]
    assert (img.encoding, img.height, img.width) == ('bgr8', 120, 160)
    assert stamp_to_ns(img.header.stamp) == 42 and img.header.frame_id == 'cam'
    pixels = np.frombuffer(bytes(img.data), np.uint8).reshape(120, 160, 3)
    # Grey input drawn with coloured dots: some pixels are no longer grey.
    assert np.count_nonzero(np.ptp(pixels.astype(int), axis=2) > 30) >= 20
