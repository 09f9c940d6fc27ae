"""A constant-angular-velocity Kalman filter on SO(3) for each object's published rotation.

Each frame's rotation of an object (a window fit chained onto the last ones, or the newest
frame posed from its cached shape) is a measurement whose precision differs by direction: a
whole box fixes its turn about every axis to a fraction of a degree, but the one face left in
view of a box that is hidden behind another fixes only its turn in the image plane, and leaves
its tilt to the noise (to first order an affine camera does not see a plane tilt, Costeira &
Kanade section 8). Left alone, those poorly fixed directions jump by degrees from frame to
frame, and each jump stays in every later rotation relative to the ones before it.

The filter weighs each measurement by its information matrix (rotation_information: from the
object's points in view) against a prediction at the object's angular velocity: well-fixed
directions follow the measurement, poorly fixed ones the motion so far. Error state
(d_theta, d_omega) in camera axes, left perturbation R <- Exp(d_theta) R; process noise is
white angular acceleration of spectral density accel_std^2. Written by hand: no maintained
Python library filters on SO(3) with per-measurement covariances (filterpy's filters are
Euclidean).
"""
import numpy as np
from scipy.spatial.transform import Rotation

# Chi-square 99.9 % quantile for 3 degrees of freedom: a measurement beyond it is an outlier
# (a wrong depth mirror for a frame, a mislabelled feature) and is down-weighted, not trusted.
_GATE = 16.27


def _exp(w):
    return Rotation.from_rotvec(w).as_matrix()


def _log(R):
    return Rotation.from_matrix(R).as_rotvec()


def rotation_jacobian(points, scale):
    """(2n, 3) d(image)/dw of points (3, n) in camera axes under R <- Exp(w) R, rows u then v per point.

    The image of point p is s R[:2] X_p + c, so a small turn moves it by s (w x P_p).
    """
    P = np.asarray(points, float)
    zero = np.zeros(P.shape[1])
    J = np.empty((P.shape[1], 2, 3))
    J[:, 0] = scale * np.column_stack([zero, P[2], -P[1]])
    J[:, 1] = scale * np.column_stack([-P[2], zero, P[0]])
    return J.reshape(-1, 3)


def rotation_information(points, scale, sigma, fixed_scale=False):
    """3x3 information (rad^-2) of one frame's rotation from points (3, n) in camera axes.

    J^T J / sigma^2 of rotation_jacobian over the centred points, with the unknown
    weak-perspective scale s (and the centroid, through the centring) eliminated by the Schur
    complement unless fixed_scale (orthographic camera).
    """
    P = np.asarray(points, float)
    P = P - P.mean(axis=1, keepdims=True)
    # d(image)/ds = R[:2] X_p = P_p[:2] / s: the scale's column, at the same (u, v) rows.
    J = np.column_stack([rotation_jacobian(P, scale), P[:2].T.ravel()])
    A = J.T @ J / float(sigma) ** 2
    if fixed_scale or A[3, 3] <= 0:
        return A[:3, :3]
    return A[:3, :3] - np.outer(A[:3, 3], A[3, :3]) / A[3, 3]


class RotationFilter:
    """Per-object constant-angular-velocity filter: step(obj, stamp_ns, R, information) -> R filtered.

    accel_std: angular acceleration std (rad/s^2) the motion model allows; floor_deg: the least
    std of any measured direction (the shape a frame is posed from has errors of its own);
    default_std_deg: of a measurement given without information.
    """

    def __init__(self, accel_std=1.0, floor_deg=0.1, default_std_deg=1.0, rate_std=1.0, reset_after=3):
        self.accel_std = float(accel_std)
        self.floor = np.deg2rad(float(floor_deg))
        self.default_std = np.deg2rad(float(default_std_deg))
        self.rate_std = float(rate_std)          # rad/s, the prior on a new object's rate
        self.reset_after = int(reset_after)
        self._states = {}                        # obj -> (stamp_ns, R, omega (3,), P (6, 6))
        self._misses = {}                        # obj -> outliers in a row

    def reset(self):
        self._states.clear()
        self._misses.clear()

    def forget(self, obj):
        self._states.pop(int(obj), None)
        self._misses.pop(int(obj), None)

    def __contains__(self, obj):
        return int(obj) in self._states

    def _measurement_cov(self, information):
        if information is None:
            return np.eye(3) * (self.default_std ** 2 + self.floor ** 2)
        info = 0.5 * (np.asarray(information, float) + np.asarray(information, float).T)
        # A direction the frame does not see at all has no information: a tiny ridge keeps
        # the inverse finite (its variance then dwarfs any prediction's).
        cov = np.linalg.inv(info + np.eye(3) * 1e-6)
        return cov + np.eye(3) * self.floor ** 2

    def predict(self, obj, stamp):
        """The rotation of obj at stamp (ns) at its filtered angular velocity, without a
        measurement (a frame that does not fix it); None for an object without a state yet."""
        obj, stamp = int(obj), int(stamp)
        state = self._states.get(obj)
        if state is None or stamp <= state[0]:
            return None
        t0, R, omega, P = state
        dt = (stamp - t0) * 1e-9
        R_pred, P = _exp(omega * dt) @ R, self._predicted_cov(P, dt)
        self._states[obj] = (stamp, R_pred, omega, P)
        return R_pred

    def _predicted_cov(self, P, dt):
        """Covariance after dt seconds of the white-acceleration model."""
        F = np.eye(6)
        F[:3, 3:] = np.eye(3) * dt
        q = self.accel_std ** 2
        Q = np.block([[np.eye(3) * q * dt ** 3 / 3, np.eye(3) * q * dt ** 2 / 2],
                      [np.eye(3) * q * dt ** 2 / 2, np.eye(3) * q * dt]])
        return F @ P @ F.T + Q

    def step(self, obj, stamp, R_meas, information=None):
        """Filtered rotation of obj at stamp (ns) given this frame's measured rotation."""
        obj, stamp = int(obj), int(stamp)
        R_meas = np.asarray(R_meas, float)
        Rm = self._measurement_cov(information)
        state = self._states.get(obj)
        if state is None or stamp <= state[0]:
            P = np.zeros((6, 6))
            P[:3, :3] = Rm
            P[3:, 3:] = np.eye(3) * self.rate_std ** 2
            self._states[obj] = (stamp, R_meas, np.zeros(3), P)
            return R_meas
        t0, R, omega, P = state
        dt = (stamp - t0) * 1e-9
        # Predict: R <- Exp(omega dt) R, omega unchanged; covariance by the white-acceleration model.
        R_pred = _exp(omega * dt) @ R
        P = self._predicted_cov(P, dt)
        # Update with the innovation log(R_meas R_pred^T). An outlier (Mahalanobis distance d^2
        # beyond the gate) has its covariance scaled by d^2 / gate, so that it moves the estimate
        # a little (refusing it outright held wrong predictions too long); reset_after outliers
        # in a row mean the motion model lost the object (a turn it did not predict): start
        # again from the measurement.
        z = _log(R_meas @ R_pred.T)
        S = P[:3, :3] + Rm
        d2 = float(z @ np.linalg.solve(S, z))
        if d2 > _GATE:
            misses = self._misses.get(obj, 0) + 1
            if misses >= self.reset_after:
                self._misses.pop(obj, None)
                self._states.pop(obj)
                return self.step(obj, stamp, R_meas, information)
            self._misses[obj] = misses
            Rm = Rm * (d2 / _GATE)
            S = P[:3, :3] + Rm
        else:
            self._misses.pop(obj, None)
        K = np.linalg.solve(S, P[:3, :]).T                 # (6, 3) = P H^T S^-1
        dx = K @ z
        P = P - K @ P[:3, :]
        P = 0.5 * (P + P.T)
        R_new = _exp(dx[:3]) @ R_pred
        self._states[obj] = (stamp, R_new, omega + dx[3:], P)
        return R_new
