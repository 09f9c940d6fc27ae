"""Feature trajectories of independently moving rigid bodies under an affine camera.

No images: points are projected directly. Used by benchmarks and tests that need
W matrices of a known size and ground truth, fast.
"""
import numpy as np
from scipy.spatial.transform import Rotation


def random_rigid_trajectories(n_points=(150, 150), F=30, noise=0.5, seed=0,
                              image_size=(640, 480), max_angle_deg=30.0,
                              max_shift_px=120.0):
    """X (F, N, 2) pixels and labels (N,) for len(n_points) bodies, orthographic camera.

    Each body: random 3-D points in a box, rotating about a random axis by up to
    max_angle_deg over the window and translating by up to max_shift_px.
    """
    rng = np.random.default_rng(seed)
    w, h = image_size
    blocks, labels = [], []
    for k, P in enumerate(n_points):
        S = rng.uniform(-60, 60, size=(3, P))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.deg2rad(rng.uniform(0.3, 1.0) * max_angle_deg)
        start = Rotation.random(random_state=rng.integers(1 << 31))
        centre0 = rng.uniform([0.25 * w, 0.25 * h], [0.75 * w, 0.75 * h])
        shift = rng.uniform(-1, 1, size=2) * max_shift_px
        t = np.linspace(0.0, 1.0, F)
        R = (Rotation.from_rotvec(np.outer(t * angle, axis)) * start).as_matrix()  # (F,3,3)
        proj = np.einsum('fij,jp->fip', R[:, :2, :], S)                           # (F,2,P)
        centres = centre0[None, :] + t[:, None] * shift[None, :]
        blocks.append(np.transpose(proj, (0, 2, 1)) + centres[:, None, :])
        labels.append(np.full(P, k))
    X = np.concatenate(blocks, axis=1)
    X = X + rng.normal(scale=noise, size=X.shape)
    return X, np.concatenate(labels)
