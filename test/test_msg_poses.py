"""Rotations <-> quaternions and PoseArray round trips."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from msg_conversions.errors import ConversionError
from msg_conversions.poses import (msg_to_poses, poses_to_msg, quaternion_to_rotation,
                                   rotation_to_quaternion)
from msg_conversions.stamps import make_header


@settings(max_examples=30, deadline=None)
@given(k=st.integers(0, 6), seed=st.integers(0, 2**31))
def test_pose_array_round_trip(k, seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(k, random_state=seed).as_matrix().reshape(k, 3, 3) if k else np.zeros((0, 3, 3))
    t = rng.normal(size=(k, 3)) * 10
    msg = poses_to_msg(R, t, make_header(123, 'camera_optical'))
    assert len(msg.poses) == k and msg.header.frame_id == 'camera_optical'
    R2, t2 = msg_to_poses(msg)
    assert R2.shape == (k, 3, 3) and t2.shape == (k, 3)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_array_equal(t2, t)
    for pose in msg.poses:
        q = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and pose.orientation.w >= 0


def test_known_quaternions():
    np.testing.assert_allclose(rotation_to_quaternion(np.eye(3)), [0, 0, 0, 1])
    # 90 degrees about z: x -> y.
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    s = np.sqrt(0.5)
    np.testing.assert_allclose(rotation_to_quaternion(Rz), [0, 0, s, s], atol=1e-15)
    np.testing.assert_allclose(quaternion_to_rotation([0, 0, s, s]), Rz, atol=1e-15)
    # 180 degrees about x, where naive trace-based formulas divide by ~0.
    Rx = np.diag([1.0, -1, -1])
    np.testing.assert_allclose(rotation_to_quaternion(Rx), [1, 0, 0, 0], atol=1e-15)
    # unnormalised quaternions are normalised; -q is the same rotation
    np.testing.assert_allclose(quaternion_to_rotation([0, 0, -3, -3]), Rz, atol=1e-15)


def test_batched_shapes_and_noisy_matrix():
    R = Rotation.random(12, random_state=0).as_matrix().reshape(3, 4, 3, 3)
    q = rotation_to_quaternion(R)
    assert q.shape == (3, 4, 4)
    np.testing.assert_allclose(quaternion_to_rotation(q), R, atol=1e-12)
    noisy = R[0, 0] + 1e-3 * np.random.default_rng(0).normal(size=(3, 3))
    q1 = rotation_to_quaternion(noisy)
    assert abs(np.linalg.norm(q1) - 1) < 1e-12
    assert np.abs(quaternion_to_rotation(q1) - R[0, 0]).max() < 5e-3


def test_errors():
    with pytest.raises(ConversionError, match=r'shape \(\.\.\., 3, 3\), not \(3, 2\)'):
        rotation_to_quaternion(np.zeros((3, 2)))
    with pytest.raises(ConversionError, match='not a proper rotation'):
        rotation_to_quaternion(np.diag([1.0, 1, -1]))
    with pytest.raises(ConversionError, match='non-finite'):
        rotation_to_quaternion(np.full((3, 3), np.nan))
    with pytest.raises(ConversionError, match='zero or non-finite'):
        quaternion_to_rotation([0.0, 0, 0, 0])
    with pytest.raises(ConversionError, match=r'translations of shape \(2, 3\)'):
        poses_to_msg(np.stack([np.eye(3)] * 2), np.zeros((3, 3)))
