"""Affine alignment of feature templates to a new image: the drift correction of KLT tracks.

Frame-to-frame Lucas-Kanade with a translation-only model drifts on surfaces that turn: the
window's best translation follows its gradient-weighted centre, not the tracked point, so a
patch deforming by D per frame moves the estimate by D c (c the centre's offset), the same way
every frame. Shi & Tomasi (1994, section 4) remove it by registering each feature's first
appearance T to the new image under an affine warp x' = A g + p of the template coordinates g.
Written here because OpenCV has no per-feature affine KLT: all features' Gauss-Newton steps are
batched (one remap per iteration for every patch), with a gain and bias for lighting.
"""
import cv2
import numpy as np


def template_grid(size):
    """(size*size, 2) pixel offsets (x, y) of a square template about its centre."""
    g = np.arange(size, dtype=np.float32) - 0.5 * (size - 1)
    gx, gy = np.meshgrid(g, g)
    return np.column_stack([gx.ravel(), gy.ravel()])


def sample(image, pts, A, grid):
    """(N, G) values of `image` at A_n g + p_n for every template offset g (bilinear)."""
    n = pts.shape[0]
    if n == 0:
        return np.zeros((0, grid.shape[0]), np.float32)
    A = np.asarray(A, np.float32)
    pts = np.asarray(pts, np.float32)
    gx, gy = grid[None, :, 0], grid[None, :, 1]
    mx = np.ascontiguousarray(A[:, 0, 0, None] * gx + A[:, 0, 1, None] * gy + pts[:, 0, None])
    my = np.ascontiguousarray(A[:, 1, 0, None] * gx + A[:, 1, 1, None] * gy + pts[:, 1, None])
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def templates(image, pts, grid):
    """(N, G) unwarped patches of `image` at pts: the first appearances align() registers to."""
    return sample(image, pts, np.tile(np.eye(2, dtype=np.float32), (len(pts), 1, 1)), grid)


def _sample_with_gradients(image, pts, A, size, wide_grid):
    """(N, G) warped patch values and their image gradients (Ix, Iy) at the same points.

    One remap of a template one texel wider all round; central differences along the template
    axes give the gradient in template coordinates, A^T grad I, mapped back through A^-T.
    """
    n = pts.shape[0]
    ext = sample(image, pts, A, wide_grid).reshape(n, size + 2, size + 2)
    I = ext[:, 1:-1, 1:-1].reshape(n, -1)
    du = 0.5 * (ext[:, 1:-1, 2:] - ext[:, 1:-1, :-2]).reshape(n, -1)
    dv = 0.5 * (ext[:, 2:, 1:-1] - ext[:, :-2, 1:-1]).reshape(n, -1)
    inv_t = np.linalg.inv(np.asarray(A, np.float32)).transpose(0, 2, 1)      # A^-T
    Ix = inv_t[:, 0, 0, None] * du + inv_t[:, 0, 1, None] * dv
    Iy = inv_t[:, 1, 0, None] * du + inv_t[:, 1, 1, None] * dv
    return I, Ix, Iy


def align(image, templates, pts, A, grid, iterations=5, max_shift=2.0, damping=1e-3):
    """Gauss-Newton refinement of (p, A) so that image(A g + p) ~ gain * T(g) + bias.

    image: float32 (H, W); templates: (N, G) first appearances on `grid` (template_grid);
    pts: (N, 2) starting positions (the LK estimates); A: (N, 2, 2) starting warps. Returns
    (pts, A, ncc) with ncc the normalised cross-correlation of the aligned patch and its
    template. A feature whose solution leaves max_shift pixels of its start, or whose steps
    fail, keeps its start.
    """
    pts0 = np.asarray(pts, np.float64)
    A0 = np.asarray(A, np.float64)
    p, A = pts0.copy(), A0.copy()
    n, G = templates.shape
    if n == 0:
        return p, A, np.zeros(0)
    T = templates.astype(np.float32)
    gx, gy = grid[:, 0], grid[:, 1]
    gain = np.ones(n)
    bias = np.zeros(n)
    size = int(round(np.sqrt(G)))
    wide_grid = template_grid(size + 2)
    for _ in range(int(iterations)):
        I, dx, dy = _sample_with_gradients(image, p, A, size, wide_grid)
        # d I(A g + p) / d(a11, a12, a21, a22, px, py), then gain and bias: (N, 8, G).
        J = np.stack([dx * gx, dx * gy, dy * gx, dy * gy, dx, dy, -T, -np.ones_like(T)], axis=1)
        r = I - gain[:, None].astype(np.float32) * T - bias[:, None].astype(np.float32)
        H = np.matmul(J, J.transpose(0, 2, 1)).astype(np.float64)            # batched BLAS
        H += damping * np.trace(H, axis1=1, axis2=2)[:, None, None] / 8.0 * np.eye(8)
        b = -np.matmul(J, r[:, :, None])[..., 0].astype(np.float64)
        try:
            step = np.linalg.solve(H, b[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        A[:, 0, 0] += step[:, 0]
        A[:, 0, 1] += step[:, 1]
        A[:, 1, 0] += step[:, 2]
        A[:, 1, 1] += step[:, 3]
        p += step[:, 4:6]
        gain += step[:, 6]
        bias += step[:, 7]
    I = sample(image, p, A, grid).astype(np.float64)
    Ic = I - I.mean(axis=1, keepdims=True)
    Tc = T.astype(np.float64) - T.mean(axis=1, keepdims=True)
    ncc = np.sum(Ic * Tc, axis=1) / np.maximum(np.linalg.norm(Ic, axis=1) * np.linalg.norm(Tc, axis=1), 1e-9)
    bad = (~np.all(np.isfinite(p), axis=1) | ~np.all(np.isfinite(A), axis=(1, 2))
           | (np.linalg.norm(p - pts0, axis=1) > max_shift))
    p[bad] = pts0[bad]
    A[bad] = A0[bad]
    ncc[bad] = -1.0
    return p, A, ncc
