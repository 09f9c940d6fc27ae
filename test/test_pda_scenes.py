"""Synthetic two-view scenes for every model of Vidal & Ma 2006 Table 1, and checks that they obey it.

The generators are shared with bench/bench_pda.py. Images are 500 x 500 pixels,
a pinhole camera with f = 500 looks at points 4-8 units away.
"""
import numpy as np

SIZE = 500.0
K_CAM = np.array([[500.0, 0, 250.0], [0, 500.0, 250.0], [0, 0, 1]])


def _rot(axis, angle):
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _labels(n, N):
    return np.repeat(np.arange(n), np.diff(np.linspace(0, N, n + 1).astype(int)))


def _project(X):
    x = X @ K_CAM.T
    return x[:, :2] / x[:, 2:3]


def _backproject(x, depth):
    return np.column_stack([x, np.ones(len(x))]) @ np.linalg.inv(K_CAM).T * depth[:, None]


def _separated(motions, x1, min_px):
    """All pairs of motions move the points by at least min_px apart on average."""
    pred = [m(x1) for m in motions]
    return all(np.mean(np.linalg.norm(pred[i] - pred[k], axis=1)) > min_px
               for i in range(len(pred)) for k in range(i))


def scene_2d(kind, n, N, noise, rng, min_px=10.0):
    """Two views of n 2-D motions ('translational', 'similarity', 'affine'): x1, x2 (N, 2), labels, params."""
    labels = _labels(n, N)
    x1 = rng.uniform(0, SIZE, (N, 2))
    c = np.array([SIZE / 2, SIZE / 2])
    while True:
        motions, params = [], []
        for _ in range(n):
            T = rng.uniform(-20, 20, 2)
            if kind == 'translational':
                A = np.eye(2)
            elif kind == 'similarity':
                lam, th = rng.uniform(0.9, 1.1), rng.uniform(-0.2, 0.2)
                A = lam * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            elif kind == 'affine':
                A = np.eye(2) + rng.uniform(-0.1, 0.1, (2, 2))
            else:
                raise ValueError(kind)
            t = c + T - A @ c  # motion about the image centre
            motions.append(lambda x, A=A, t=t: x @ A.T + t)
            params.append(np.column_stack([A, t]))
        if _separated(motions, x1, min_px):
            break
    x2 = np.empty_like(x1)
    for i in range(n):
        x2[labels == i] = motions[i](x1[labels == i])
    return (x1 + rng.normal(0, noise, x1.shape), x2 + rng.normal(0, noise, x2.shape),
            labels, params)


def scene_translational_3d(n, N, noise, rng):
    """n 3-D translations of points 4-8 units away: x1, x2 (N, 2) pixels, labels, unit translations (n, 3)."""
    labels = _labels(n, N)
    X = _backproject(rng.uniform(0, SIZE, (N, 2)), rng.uniform(4, 8, N))
    while True:
        T = rng.normal(size=(n, 3))
        T /= np.linalg.norm(T, axis=1, keepdims=True)
        G = np.abs(T @ T.T) - np.eye(n)
        if G.max() < np.cos(np.radians(20)):
            break
    X2 = X + T[labels]
    x1, x2 = _project(X), _project(X2)
    return (x1 + rng.normal(0, noise, x1.shape), x2 + rng.normal(0, noise, x2.shape), labels, T)


def _rigid_motions(n, rng, angle=(0.05, 0.25), t_norm=1.0):
    Rs, Ts = [], []
    for _ in range(n):
        Rs.append(_rot(rng.normal(size=3), rng.uniform(*angle)))
        t = rng.normal(size=3)
        Ts.append(t_norm * t / np.linalg.norm(t))
    return Rs, Ts


def scene_rigid(n, N, noise, rng):
    """n rigid motions (R_i, T_i) of 3-D points 4-8 units away: x1, x2, labels, fundamental matrices."""
    labels = _labels(n, N)
    X = _backproject(rng.uniform(0, SIZE, (N, 2)), rng.uniform(4, 8, N))
    Rs, Ts = _rigid_motions(n, rng)
    X2 = np.empty_like(X)
    Fs = []
    Kinv = np.linalg.inv(K_CAM)
    for i in range(n):
        X2[labels == i] = X[labels == i] @ Rs[i].T + Ts[i]
        t = Ts[i]
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        Fs.append(Kinv.T @ tx @ Rs[i] @ Kinv)
    x1, x2 = _project(X), _project(X2)
    return (x1 + rng.normal(0, noise, x1.shape), x2 + rng.normal(0, noise, x2.shape), labels, Fs)


def scene_planes(n, N, noise, rng, degenerate=False):
    """n planes each with its own rigid motion: x1, x2, labels, pixel homographies H_i (H[2,2] = 1).

    degenerate=True: fronto-parallel planes (normal [0,0,1]) under pure translations, the
    case of Example 1 where the (1,2) complexification gives n equal complex epipoles.
    """
    labels = _labels(n, N)
    x1 = rng.uniform(0, SIZE, (N, 2))
    X = np.empty((N, 3))
    Hs = []
    Kinv = np.linalg.inv(K_CAM)
    for i in range(n):
        if degenerate:
            nrm, d = np.array([0, 0, 1.0]), rng.uniform(4, 8)
            R, T = np.eye(3), rng.normal(size=3)
            T /= np.linalg.norm(T)
        else:
            nrm = _rot(rng.normal(size=3), rng.uniform(0, 0.7)) @ np.array([0, 0, 1.0])
            d = rng.uniform(4, 8)
            (R,), (T,) = _rigid_motions(1, rng)
        rays = np.column_stack([x1[labels == i], np.ones((labels == i).sum())]) @ Kinv.T
        X[labels == i] = rays * (d / (rays @ nrm))[:, None]
        H = K_CAM @ (R + np.outer(T, nrm) / d) @ Kinv
        Hs.append(H / H[2, 2])
    x2 = np.empty_like(x1)
    for i in range(n):
        p = np.column_stack([x1[labels == i], np.ones((labels == i).sum())]) @ Hs[i].T
        x2[labels == i] = p[:, :2] / p[:, 2:]
    return (x1 + rng.normal(0, noise, x1.shape), x2 + rng.normal(0, noise, x2.shape), labels, Hs)


def frames(x1, x2):
    """(2, N, 2) trajectory array of two views."""
    return np.stack([x1, x2])


# --- the scenes obey their models exactly without noise ----------------------

def test_scene_2d_obeys_affine_model():
    rng = np.random.default_rng(0)
    x1, x2, labels, params = scene_2d('affine', 3, 90, 0.0, rng)
    for i, A in enumerate(params):
        m = labels == i
        np.testing.assert_allclose(x2[m], x1[m] @ A[:, :2].T + A[:, 2], atol=1e-9)


def test_scene_rigid_obeys_epipolar_constraint():
    rng = np.random.default_rng(1)
    x1, x2, labels, Fs = scene_rigid(2, 40, 0.0, rng)
    h1 = np.column_stack([x1, np.ones(40)])
    h2 = np.column_stack([x2, np.ones(40)])
    for i, F in enumerate(Fs):
        m = labels == i
        r = np.einsum('ij,jk,ik->i', h2[m], F, h1[m]) / np.linalg.norm(F)
        assert np.max(np.abs(r)) < 1e-9
        # and the other motion's points do not satisfy it
        assert np.median(np.abs(np.einsum('ij,jk,ik->i', h2[~m], F, h1[~m]))) / np.linalg.norm(F) > 1e-6
