"""Every conversion's message over real DDS: two nodes, one executor, a private context."""
import os
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from msg_conversions.camera_info import camera_info_to_intrinsics, intrinsics_to_camera_info  # noqa: E402
from msg_conversions.clouds import (cloud_to_features, cloud_to_labels, features_to_cloud,  # noqa: E402
                                    labels_to_cloud, make_features, make_labels)
from msg_conversions.diagnostics import make_array, make_status, status_values  # noqa: E402
from msg_conversions.image import (compressed_to_numpy, image_to_numpy, numpy_to_compressed,  # noqa: E402
                                   numpy_to_image)
from msg_conversions.markers import markers_to_objects, objects_to_markers  # noqa: E402
from msg_conversions.poses import msg_to_poses, poses_to_msg  # noqa: E402
from msg_conversions.stamps import make_header, stamp_to_ns  # noqa: E402

TOPICS = {
    'image': Image, 'compressed': CompressedImage, 'features': PointCloud2, 'labels': PointCloud2,
    'poses': PoseArray, 'objects': MarkerArray, 'diagnostics': DiagnosticArray,
    'camera_info': CameraInfo,
}
STAMP = 1_700_000_000_123_456_789


class Talker(Node):
    def __init__(self, **kwargs):
        super().__init__('smoke_talker', **kwargs)
        self.pubs = {name: self.create_publisher(t, 'smoke/' + name, 10) for name, t in TOPICS.items()}


class Listener(Node):
    def __init__(self, **kwargs):
        super().__init__('smoke_listener', **kwargs)
        self.received = {}
        self.subs = [self.create_subscription(t, 'smoke/' + name, self._store(name), 10)
                     for name, t in TOPICS.items()]

    def _store(self, name):
        def callback(msg):
            self.received[name] = msg
        return callback


def _spin_until(executor, condition, timeout):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


@pytest.fixture
def nodes():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    talker, listener = Talker(context=ctx), Listener(context=ctx)
    executor.add_node(talker)
    executor.add_node(listener)
    try:
        yield executor, talker, listener
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()
        ctx.try_shutdown()


def test_every_message_type_survives_dds(nodes):
    executor, talker, listener = nodes
    rng = np.random.default_rng(0)
    header = make_header(STAMP, 'camera_optical')
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    png = rng.integers(0, 2**16, (20, 30), dtype=np.uint16)
    feats = make_features(np.arange(50), rng.uniform(0, 640, (50, 2)), rng.uniform(0, 2, 50))
    labels = make_labels(np.arange(50), rng.uniform(0, 640, (50, 2)), rng.integers(-1, 3, 50))
    R = Rotation.random(3, random_state=1).as_matrix()
    t = rng.normal(size=(3, 3))
    uv = [rng.uniform(0, 640, (5, 2)), rng.uniform(0, 640, (7, 2))]
    K = np.array([[500.0, 0, 32], [0, 500, 24], [0, 0, 1]])
    sent = {
        'image': numpy_to_image(image, 'rgb8', header),
        'compressed': numpy_to_compressed(png, 'png', header, encoding='mono16'),
        'features': features_to_cloud(feats, header),
        'labels': labels_to_cloud(labels, header),
        'poses': poses_to_msg(R, t, header),
        'objects': objects_to_markers([1, 4], uv, header),
        'diagnostics': make_array([make_status('smoke', 'hw', 'OK', 'fine', {'rate': 30.0})], header),
        'camera_info': intrinsics_to_camera_info(K, np.zeros(5), 64, 48, header=header),
    }
    assert _spin_until(executor, lambda: all(p.get_subscription_count() >= 1
                                             for p in talker.pubs.values()), 20.0), 'no DDS discovery'
    for name, msg in sent.items():
        talker.pubs[name].publish(msg)
    assert _spin_until(executor, lambda: len(listener.received) == len(TOPICS), 20.0), \
        f'missing: {set(TOPICS) - set(listener.received)}'
    got = listener.received
    for name in ('image', 'compressed', 'features', 'labels', 'poses', 'diagnostics', 'camera_info'):
        assert stamp_to_ns(got[name].header) == STAMP and got[name].header.frame_id == 'camera_optical'
    np.testing.assert_array_equal(image_to_numpy(got['image']), image)
    out, encoding = compressed_to_numpy(got['compressed'])
    assert encoding == 'mono16'
    np.testing.assert_array_equal(out, png)
    for name in feats.dtype.names:
        np.testing.assert_array_equal(cloud_to_features(got['features'])[name], feats[name])
    for name in labels.dtype.names:
        np.testing.assert_array_equal(cloud_to_labels(got['labels'])[name], labels[name])
    R2, t2 = msg_to_poses(got['poses'])
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_array_equal(t2, t)
    objects = markers_to_objects(got['objects'])
    assert sorted(objects) == [1, 4]
    np.testing.assert_allclose(objects[4], uv[1], rtol=1e-12)
    assert got['objects'].markers[0].action == 3  # DELETEALL
    assert status_values(got['diagnostics'].status[0]) == {'rate': '30'}
    intr = camera_info_to_intrinsics(got['camera_info'])
    np.testing.assert_array_equal(intr.K, K)
    assert (intr.width, intr.height) == (64, 48)
