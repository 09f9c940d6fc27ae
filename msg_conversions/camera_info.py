"""sensor_msgs/CameraInfo <-> intrinsics (K, distortion)."""
from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import CameraInfo

from msg_conversions.errors import ConversionError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a camera: K (3,3), distortion D (n,), image size and model name."""

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int
    distortion_model: str

    @property
    def fx(self):
        return float(self.K[0, 0])

    @property
    def fy(self):
        return float(self.K[1, 1])

    @property
    def cx(self):
        return float(self.K[0, 2])

    @property
    def cy(self):
        return float(self.K[1, 2])


def camera_info_to_intrinsics(msg):
    """sensor_msgs/CameraInfo -> Intrinsics; ConversionError for an uncalibrated (all-zero) K."""
    K = np.asarray(msg.k, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise ConversionError('CameraInfo K has non-finite entries')
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ConversionError(
            f'CameraInfo is uncalibrated (focal lengths fx={K[0, 0]}, fy={K[1, 1]} not positive)')
    return Intrinsics(K=K, D=np.asarray(msg.d, dtype=float).copy(), width=int(msg.width),
                      height=int(msg.height), distortion_model=str(msg.distortion_model))


def intrinsics_to_camera_info(intrinsics, D=None, width=None, height=None,
                              distortion_model=None, header=None):
    """Intrinsics (or K with D, width, height) -> sensor_msgs/CameraInfo with R = I and P = [K | 0]."""
    if isinstance(intrinsics, Intrinsics):
        K, D = intrinsics.K, intrinsics.D if D is None else D
        width = intrinsics.width if width is None else width
        height = intrinsics.height if height is None else height
        distortion_model = intrinsics.distortion_model if distortion_model is None else distortion_model
    else:
        K = intrinsics
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ConversionError(f'K must be 3 x 3, not {K.shape}')
    D = np.zeros(5) if D is None else np.asarray(D, dtype=float).reshape(-1)
    msg = CameraInfo()
    if header is not None:
        msg.header = header
    msg.width, msg.height = int(width or 0), int(height or 0)
    msg.distortion_model = 'plumb_bob' if distortion_model is None else str(distortion_model)
    msg.d = D.tolist()
    msg.k = K.reshape(-1).tolist()
    msg.r = np.eye(3).reshape(-1).tolist()
    msg.p = np.hstack([K, np.zeros((3, 1))]).reshape(-1).tolist()
    return msg
