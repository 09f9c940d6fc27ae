"""Rotations, quaternions (x, y, z, w as geometry_msgs orders them) and geometry_msgs/PoseArray."""
import numpy as np
from geometry_msgs.msg import Pose, PoseArray
from scipy.spatial.transform import Rotation

from msg_conversions.errors import ConversionError


def rotation_to_quaternion(R):
    """(...,3,3) rotation matrices -> (...,4) unit quaternions xyzw with w >= 0.

    scipy's from_matrix takes the nearest rotation (Markley's method), so slightly
    non-orthogonal estimates still give a sensible quaternion.
    """
    R = np.asarray(R, dtype=float)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ConversionError(f'rotation matrices must have shape (..., 3, 3), not {R.shape}')
    flat = R.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(R.shape[:-2] + (4,))
    if not np.all(np.isfinite(flat)):
        raise ConversionError('rotation matrix has non-finite entries')
    if np.any(np.linalg.det(flat) <= 0):
        raise ConversionError('rotation matrix is not a proper rotation (determinant <= 0)')
    q = Rotation.from_matrix(flat).as_quat()
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def quaternion_to_rotation(q):
    """(...,4) quaternions xyzw (normalised here) -> (...,3,3) rotation matrices."""
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 4:
        raise ConversionError(f'quaternions must have shape (..., 4), not {q.shape}')
    flat = q.reshape(-1, 4)
    if flat.shape[0] == 0:
        return np.zeros(q.shape[:-1] + (3, 3))
    norms = np.linalg.norm(flat, axis=1)
    if not np.all(np.isfinite(norms)) or np.any(norms < 1e-12):
        raise ConversionError('quaternion is zero or non-finite')
    return Rotation.from_quat(flat / norms[:, None]).as_matrix().reshape(q.shape[:-1] + (3, 3))


def poses_to_msg(rotations, translations, header=None):
    """(K,3,3) rotations and (K,3) translations -> geometry_msgs/PoseArray with K poses."""
    rotations = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    translations = np.asarray(translations, dtype=float)
    if translations.ndim != 2 or translations.shape[1] != 3 or len(translations) != len(rotations):
        raise ConversionError(
            f'{len(rotations)} rotations need translations of shape ({len(rotations)}, 3), '
            f'not {translations.shape}')
    if not np.all(np.isfinite(translations)):
        raise ConversionError('translation has non-finite entries')
    quats = rotation_to_quaternion(rotations)
    msg = PoseArray()
    if header is not None:
        msg.header = header
    poses = []
    for q, t in zip(quats.tolist(), translations.tolist()):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = t
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
        poses.append(pose)
    msg.poses = poses
    return msg


def msg_to_poses(msg):
    """geometry_msgs/PoseArray -> ((K,3,3) rotations, (K,3) translations)."""
    t = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses],
                 dtype=float).reshape(-1, 3)
    q = np.array([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
                  for p in msg.poses], dtype=float).reshape(-1, 4)
    return quaternion_to_rotation(q), t
