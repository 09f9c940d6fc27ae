"""Camera models and smooth rigid trajectories for the synthetic scenes.

Frames: the camera optical frame (x right, y down, z forward), pixel (u, v)
with pixel centres on integers. The affine models are those of Costeira &
Kanade 1998 section 2 (orthographic) and the scaled orthographic
(weak-perspective) camera, applied per object at its centroid depth.
"""
from dataclasses import dataclass

import cv2
import numpy as np

CAMERA_MODELS = ('orthographic', 'weak-perspective', 'pinhole')


def rodrigues(rotvec):
    """Rotation vector (3,) -> rotation matrix (3,3)."""
    return cv2.Rodrigues(np.asarray(rotvec, dtype=float).reshape(3, 1))[0]


def random_rotation(rng):
    """A uniformly distributed rotation (from a random unit quaternion)."""
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclass
class Camera:
    """Intrinsics plus a projection model; `depth0` fixes the orthographic scale f / depth0."""

    width: int
    height: int
    f: float
    model: str = 'weak-perspective'
    depth0: float = 4.0

    def __post_init__(self):
        if self.model not in CAMERA_MODELS:
            raise ValueError(f'unknown camera model {self.model!r} (use one of {CAMERA_MODELS})')

    @property
    def cx(self):
        return (self.width - 1) / 2.0

    @property
    def cy(self):
        return (self.height - 1) / 2.0

    @property
    def K(self):
        return np.array([[self.f, 0.0, self.cx], [0.0, self.f, self.cy], [0.0, 0.0, 1.0]])

    def project(self, P, centroid_depth):
        """Camera-frame points (..., 3) of one object -> pixels (..., 2).

        centroid_depth is the object's centroid z, the weak-perspective scale depth.
        """
        P = np.asarray(P, dtype=float)
        if self.model == 'pinhole':
            z = P[..., 2:3]
        elif self.model == 'weak-perspective':
            z = float(centroid_depth)
        else:
            z = self.depth0
        return self.f * P[..., :2] / z + np.array([self.cx, self.cy])

    def view_direction(self, P):
        """Viewing ray towards points P (..., 3), for back-face culling."""
        if self.model == 'pinhole':
            return np.asarray(P, dtype=float)
        return np.broadcast_to(np.array([0.0, 0.0, 1.0]), np.shape(P))


@dataclass
class SmoothMotion:
    """A smooth world pose over frames t: drift plus one slow oscillation.

    R(t) = Exp(w t + a sin(2 pi t / T)) R0,  x(t) = x0 + v t + b sin(2 pi t / T + phase).
    """

    R0: np.ndarray
    x0: np.ndarray
    w: np.ndarray = None
    v: np.ndarray = None
    a: np.ndarray = None
    b: np.ndarray = None
    period: float = 120.0
    phase: float = 0.0

    def __post_init__(self):
        zero = np.zeros(3)
        self.R0 = np.asarray(self.R0, dtype=float)
        self.x0 = np.asarray(self.x0, dtype=float)
        self.w, self.v, self.a, self.b = (
            zero if x is None else np.asarray(x, dtype=float)
            for x in (self.w, self.v, self.a, self.b))

    def __call__(self, t):
        s = np.sin(2 * np.pi * t / self.period)
        R = rodrigues(self.w * t + self.a * s) @ self.R0
        x = self.x0 + self.v * t + self.b * np.sin(2 * np.pi * t / self.period + self.phase)
        return R, x


def static_pose(R0=None, x0=(0.0, 0.0, 0.0)):
    """A motion that stays put (the default camera)."""
    return SmoothMotion(np.eye(3) if R0 is None else R0, x0)


def to_camera(R_cam, c_cam, R_obj, x_obj):
    """World pose of an object -> its pose in the optical frame of a camera at (R_cam, c_cam)."""
    return R_cam.T @ R_obj, R_cam.T @ (x_obj - c_cam)
