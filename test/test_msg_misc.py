"""Stamps, headers, camera info, diagnostics and object markers."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given, settings, strategies as st
from sensor_msgs.msg import CameraInfo
from visualization_msgs.msg import Marker

from msg_conversions.camera_info import Intrinsics, camera_info_to_intrinsics, intrinsics_to_camera_info
from msg_conversions.diagnostics import make_array, make_status, status_level, status_values
from msg_conversions.errors import ConversionError
from msg_conversions.markers import markers_to_objects, object_colour, object_colour_bgr8, objects_to_markers
from msg_conversions.stamps import make_header, ns_to_stamp, stamp_to_ns


@settings(max_examples=50, deadline=None)
@given(ns=st.integers(-2**31 * 10**9, 2**31 * 10**9 - 1))
def test_stamp_round_trip(ns):
    stamp = ns_to_stamp(ns)
    assert 0 <= stamp.nanosec < 10**9
    assert stamp_to_ns(stamp) == ns
    assert stamp_to_ns(make_header(ns, 'f')) == ns


def test_stamps_known_values_and_errors():
    assert stamp_to_ns(Time(sec=3, nanosec=5)) == 3_000_000_005
    from rclpy.time import Time as RclpyTime
    assert stamp_to_ns(RclpyTime(nanoseconds=12_345)) == 12_345
    t = ns_to_stamp(1_500_000_000)
    assert (t.sec, t.nanosec) == (1, 500_000_000)
    h = make_header(Time(sec=2, nanosec=1), 'camera')
    assert (h.stamp.sec, h.stamp.nanosec, h.frame_id) == (2, 1, 'camera')
    with pytest.raises(ConversionError, match='does not fit builtin_interfaces/Time'):
        ns_to_stamp(2**31 * 10**9)


def test_camera_info_round_trip():
    K = np.array([[500.0, 0, 320.5], [0, 505, 240.25], [0, 0, 1]])
    D = np.array([0.1, -0.2, 0.001, 0.002, 0.05])
    msg = intrinsics_to_camera_info(K, D, 640, 480, header=make_header(9, 'cam'))
    assert msg.header.frame_id == 'cam' and msg.distortion_model == 'plumb_bob'
    np.testing.assert_array_equal(np.reshape(msg.p, (3, 4))[:, :3], K)
    intr = camera_info_to_intrinsics(msg)
    np.testing.assert_array_equal(intr.K, K)
    np.testing.assert_array_equal(intr.D, D)
    assert (intr.width, intr.height, intr.distortion_model) == (640, 480, 'plumb_bob')
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (500.0, 505.0, 320.5, 240.25)
    again = camera_info_to_intrinsics(intrinsics_to_camera_info(intr))
    np.testing.assert_array_equal(again.K, K)
    assert isinstance(again, Intrinsics)


def test_uncalibrated_camera_info():
    with pytest.raises(ConversionError, match='^CameraInfo is uncalibrated'):
        camera_info_to_intrinsics(CameraInfo())


def test_diagnostics():
    status = make_status('ms_ros/tracker', 'camera', 'WARN', 'slow',
                         {'rate_hz': 29.97123456, 'objects': 3, 'ok': True, 'name': 'x'})
    assert status_level(status) == 1 and status.level == b'\x01'
    assert status_values(status) == {'rate_hz': '29.9712', 'objects': '3', 'ok': 'True', 'name': 'x'}
    assert status_level(make_status('a', 'b', 2, 'm', {})) == 2
    arr = make_array([status], make_header(42))
    assert stamp_to_ns(arr.header) == 42 and arr.status[0].name == 'ms_ros/tracker'
    with pytest.raises(ConversionError, match="diagnostic level 'LOUD'"):
        make_status('a', 'b', 'LOUD', 'm', {})


def test_palette_is_stable_and_distinct():
    colours = [object_colour(i) for i in range(30)]
    assert colours == [object_colour(i) for i in range(30)]
    assert len(set(colours)) == 30
    assert all(0 <= c <= 1 for rgb in colours for c in rgb)
    assert object_colour(-1) not in colours
    r, g, b = object_colour(0)
    assert object_colour_bgr8(0) == (round(b * 255), round(g * 255), round(r * 255))


def test_objects_to_markers():
    header = make_header(77, 'camera_optical')
    uv0 = np.array([[10.0, 20.0], [30.0, 40.0], [np.nan, 1.0]])
    uv5 = np.array([[100.0, 200.0]])
    msg = objects_to_markers([0, 5], [uv0, uv5], header)
    kinds = [(m.ns, m.id, m.type, m.action) for m in msg.markers]
    assert kinds[0][3] == Marker.DELETEALL
    assert kinds[1:] == [('ms_ros', 0, Marker.POINTS, Marker.ADD),
                         ('ms_ros/labels', 0, Marker.TEXT_VIEW_FACING, Marker.ADD),
                         ('ms_ros', 5, Marker.POINTS, Marker.ADD),
                         ('ms_ros/labels', 5, Marker.TEXT_VIEW_FACING, Marker.ADD)]
    assert all(m.header.frame_id == 'camera_optical' and stamp_to_ns(m.header) == 77 for m in msg.markers)
    pts = msg.markers[1]
    assert [(p.x, p.y, p.z) for p in pts.points] == [(0.01, 0.02, 0.0), (0.03, 0.04, 0.0)]
    assert (pts.color.r, pts.color.g, pts.color.b, pts.color.a) == pytest.approx((*object_colour(0), 1.0))
    assert msg.markers[2].text == 'object 0 (2)'
    assert msg.markers[4].pose.position.y < 0.2  # label above the points
    objects = markers_to_objects(msg)
    assert sorted(objects) == [0, 5]
    np.testing.assert_allclose(objects[0], uv0[:2])
    np.testing.assert_allclose(objects[5], uv5)
    custom = objects_to_markers([2], [uv5], header, colours=[(1.0, 0.0, 0.0)], ns='seg', scale=0.01)
    assert custom.markers[1].ns == 'seg' and custom.markers[1].color.r == 1.0
    assert custom.markers[1].points[0].x == pytest.approx(1.0)
    with pytest.raises(ConversionError, match='2 object ids but 1 point sets'):
        objects_to_markers([0, 1], [uv0], header)
