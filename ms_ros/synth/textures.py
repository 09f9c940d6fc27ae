"""Random surface textures rich in corners, so that a KLT tracker finds many features.

Sizes are given in metres and rasterised at `density` texels per metre, so a
scene looks the same at every image resolution.
"""
import cv2
import numpy as np

TEXTURE_KINDS = ('blobs', 'checker', 'noise')


def _lowpass_noise(rng, shape, sigma_texels):
    """Gaussian noise blurred to a correlation length of sigma_texels, scaled to [0, 1]."""
    n = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), max(sigma_texels, 0.5))
    lo, hi = float(n.min()), float(n.max())
    return (n - lo) / max(hi - lo, 1e-6)


def _draw_blobs(rng, tex, density, count, r_min=0.02, r_max=0.06):
    """Filled discs and rectangles of random grey over tex (in place)."""
    h, w = tex.shape
    for _ in range(count):
        level = float(rng.uniform(0, 255))
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        r = rng.uniform(r_min, r_max) * density
        if rng.random() < 0.7:
            cv2.circle(tex, (int(cx * 16), int(cy * 16)), max(int(r * 16), 16), level, -1,
                       cv2.LINE_AA, 4)
        else:
            dx, dy = r * rng.uniform(0.5, 1.5), r * rng.uniform(0.5, 1.5)
            box = ((cx, cy), (2 * dx, 2 * dy), float(rng.uniform(0, 180)))
            pts = np.round(cv2.boxPoints(box) * 16).astype(np.int32)
            cv2.fillConvexPoly(tex, pts, level, cv2.LINE_AA, 4)


def make_texture(rng, width_m, height_m, density, kind='blobs', scale=1.0):
    """Float32 grey texture in [0, 255] for a width_m x height_m face; scale: blob size factor."""
    if kind not in TEXTURE_KINDS:
        raise ValueError(f'unknown texture kind {kind!r} (use one of {TEXTURE_KINDS})')
    w = max(int(round(width_m * density)), 8)
    h = max(int(round(height_m * density)), 8)
    area = width_m * height_m
    if kind == 'noise':
        # Two octaves of band-limited noise: corners everywhere, no flat patches, and about as
        # strong as the blobs' and checkers' (the detector keeps the strongest corners of the
        # whole image: a softer surface next to them would get few tracks).
        tex = 255 * (0.5 * _lowpass_noise(rng, (h, w), 0.02 * scale * density)
                     + 0.5 * _lowpass_noise(rng, (h, w), 0.006 * scale * density))
        tex = (tex - tex.mean()) * 2.5 + 128
    else:
        tex = (60 + 140 * _lowpass_noise(rng, (h, w), 0.08 * scale * density)).astype(np.float32)
        if kind == 'checker':
            cell = 0.1 * scale * density
            yy, xx = np.mgrid[0:h, 0:w]
            ij = (yy // cell).astype(int) * 1000 + (xx // cell).astype(int)
            levels = rng.uniform(20, 235, size=int(ij.max()) + 1).astype(np.float32)
            tex = 0.5 * tex + 0.5 * levels[ij]
        _draw_blobs(rng, tex, density, int(round(area * 260 / scale ** 2)),
                    0.02 * scale, 0.06 * scale)
    # Slight blur: band-limit the texture so warping it does not alias.
    tex = cv2.GaussianBlur(tex.astype(np.float32), (0, 0), 0.7)
    return np.clip(tex, 0, 255).astype(np.float32)


def tint(gray, rgb):
    """Grey texture (H,W) -> colour (H,W,3) float32 under an rgb tint in [0, 1]."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return gray[..., None] * (0.35 + 0.65 * rgb) + 25 * (1 - rgb)
