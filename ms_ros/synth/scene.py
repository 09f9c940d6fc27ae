"""Rigid bodies made of textured planar faces (or transparent point clouds) and their renderer.

Faces are warped with the exact plane-to-image homography of each camera model
(cv2.warpPerspective on the face's bounding box), bodies drawn far to near
(painter's order) with back faces culled. Transparent bodies are sparse point
clouds drawn as additive Gaussian spots (the three transparent objects of
Costeira & Kanade 1998, section 6.1).
"""
from dataclasses import dataclass, field

import cv2
import numpy as np

from ms_ros.synth.geometry import Camera, SmoothMotion, static_pose, to_camera
from ms_ros.synth.textures import _lowpass_noise, make_texture, tint

NO_OBJECT = 255


@dataclass
class Face:
    """Planar quad with corners c - u - v, c + u - v, c + u + v, c - u + v; outward normal u x v."""

    center: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: np.ndarray
    two_sided: bool = False

    @property
    def corners(self):
        c, u, v = self.center, self.u, self.v
        return np.array([c - u - v, c + u - v, c + u + v, c - u + v])

    @property
    def normal(self):
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)

    @property
    def area(self):
        return 4 * np.linalg.norm(np.cross(self.u, self.v))


@dataclass
class Body:
    """One rigid object: textured faces, or (transparent) a point cloud with spot amplitudes."""

    name: str
    motion: SmoothMotion
    faces: list = field(default_factory=list)
    points: np.ndarray = None
    amplitudes: np.ndarray = None

    @property
    def transparent(self):
        return self.points is not None


def _texture(rng, w, h, density, kind, colour, scale=1.0):
    tex = make_texture(rng, w, h, density, kind, scale)
    return tex if colour is None else tint(tex, colour)


def box_faces(rng, size, density, kind='blobs', colour=None):
    """Six outward-facing textured faces of a box of full extents `size`, centred on the origin."""
    a, b, c = np.asarray(size, dtype=float) / 2
    X, Y, Z = np.eye(3)
    specs = [(c * Z, a * X, b * Y), (-c * Z, -a * X, b * Y),
             (a * X, b * Y, c * Z), (-a * X, -b * Y, c * Z),
             (b * Y, c * Z, a * X), (-b * Y, -c * Z, a * X)]
    return [Face(ctr, u, v, _texture(rng, 2 * np.linalg.norm(u), 2 * np.linalg.norm(v),
                                     density, kind, colour))
            for ctr, u, v in specs]


def plane_faces(rng, width, height, density, kind='blobs', colour=None, scale=1.0):
    """One two-sided textured rectangle in the object's x-y plane (a planar body, rank 3)."""
    u, v = np.array([width / 2, 0.0, 0.0]), np.array([0.0, height / 2, 0.0])
    return [Face(np.zeros(3), u, v, _texture(rng, width, height, density, kind, colour, scale),
                 two_sided=True)]


@dataclass
class Scene:
    """Bodies, a camera and its motion; render(t) gives the image and the true object-id mask."""

    name: str
    camera: Camera
    bodies: list
    camera_motion: SmoothMotion = None
    background: np.ndarray = None
    noise_sigma: float = 2.0
    colour: bool = False
    seed: int = 0
    spot_sigma: float = 1.4

    def __post_init__(self):
        if self.camera_motion is None:
            self.camera_motion = static_pose()
        shape = (self.camera.height, self.camera.width) + ((3,) if self.colour else ())
        if self.background is None:
            self.background = np.zeros(shape, np.float32)
        self.background = np.broadcast_to(self.background, shape).astype(np.float32)

    @property
    def n_objects(self):
        return len(self.bodies)

    @property
    def encoding(self):
        return 'rgb8' if self.colour else 'mono8'

    def poses(self, t):
        """True poses at frame t in the camera optical frame: rotations (K,3,3), centroids (K,3)."""
        Rc, cc = self.camera_motion(t)
        out = [to_camera(Rc, cc, *body.motion(t)) for body in self.bodies]
        return np.array([R for R, _ in out]), np.array([x for _, x in out])

    def render(self, t, image=True):
        """(image uint8 or None, mask uint8) at frame t; mask = body index, NO_OBJECT elsewhere."""
        cam = self.camera
        img = self.background.copy() if image else None
        mask = np.full((cam.height, cam.width), NO_OBJECT, np.uint8)
        Rs, xs = self.poses(t)
        spots = []
        for k in np.argsort(-xs[:, 2], kind='stable'):
            body = self.bodies[k]
            if body.transparent:
                spots.append((k, body.points @ Rs[k].T + xs[k], body.amplitudes))
                continue
            for face in body.faces:
                self._draw_face(img, mask, k, face, Rs[k], xs[k])
        if spots:
            self._draw_spots(img, mask, spots)
        if image:
            noise_rng = np.random.default_rng([self.seed, 0x5EED, int(t)])
            img = img + noise_rng.normal(0.0, self.noise_sigma, img.shape).astype(np.float32)
            img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        return img, mask

    def face_visible(self, face, R, x):
        """Front-facing test of one face of a body at pose (R, x)."""
        if face.two_sided:
            return True
        P = face.center @ R.T + x
        return float((R @ face.normal) @ self.camera.view_direction(P)) < 0

    def _draw_face(self, img, mask, k, face, R, x):
        cam = self.camera
        P = face.corners @ R.T + x
        if cam.model == 'pinhole' and P[:, 2].min() < 0.05:
            return
        n = R @ face.normal
        ray = cam.view_direction(P.mean(axis=0))
        cos = float(n @ ray) / max(np.linalg.norm(ray), 1e-12)
        if not face.two_sided and cos >= 0:
            return
        uv = cam.project(P, x[2]).astype(np.float32)
        if abs(cv2.contourArea(uv)) < 1.0:
            return
        x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
        x1 = min(int(np.ceil(uv[:, 0].max())) + 1, cam.width)
        y1 = min(int(np.ceil(uv[:, 1].max())) + 1, cam.height)
        if x1 <= x0 or y1 <= y0:
            return
        local = uv - np.array([x0, y0], np.float32)
        cover = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(cover, np.round(local * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        inside = cover.astype(bool)
        mask[y0:y1, x0:x1][inside] = k
        if img is None:
            return
        th, tw = face.texture.shape[:2]
        src = np.array([[0, 0], [tw - 1, 0], [tw - 1, th - 1], [0, th - 1]], np.float32)
        H = cv2.getPerspectiveTransform(src, local)
        warped = cv2.warpPerspective(face.texture, H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        # Lambertian-ish shading keeps the faces of a box distinguishable.
        shade = 0.7 + 0.3 * abs(cos)
        img[y0:y1, x0:x1][inside] = warped[inside] * shade

    def _draw_spots(self, img, mask, spots):
        cam = self.camera
        s = self.spot_sigma
        r = int(np.ceil(3 * s))
        g = np.arange(-r, r + 1, dtype=np.float32)
        order = []
        for k, P, amps in spots:
            uv = cam.project(P, float(np.mean(P[:, 2])))
            for (u, v), z, a in zip(uv, P[:, 2], amps):
                order.append((-z, k, u, v, a))
        order.sort(key=lambda e: e[0])
        for _, k, u, v, a in order:
            iu, iv = int(round(u)), int(round(v))
            if not (-r <= iu < cam.width + r and -r <= iv < cam.height + r):
                continue
            cv2.circle(mask, (iu, iv), int(round(1.5 * s)), int(k), -1)
            if img is None:
                continue
            y0, y1 = max(iv - r, 0), min(iv + r + 1, cam.height)
            x0, x1 = max(iu - r, 0), min(iu + r + 1, cam.width)
            gy = np.exp(-0.5 * ((g + iv - v) / s) ** 2)[y0 - iv + r:y1 - iv + r]
            gx = np.exp(-0.5 * ((g + iu - u) / s) ** 2)[x0 - iu + r:x1 - iu + r]
            patch = a * np.outer(gy, gx)
            if img.ndim == 3:
                patch = patch[..., None]
            img[y0:y1, x0:x1] += patch


def smooth_background(rng, camera, level=95.0, contrast=25.0, colour=False):
    """A low-contrast, corner-free backdrop for static-camera scenes (not an object: mask 255)."""
    shape = (camera.height, camera.width)
    bg = level + contrast * (_lowpass_noise(rng, shape, 0.12 * camera.width) - 0.5)
    bg = bg.astype(np.float32)
    return np.repeat(bg[..., None], 3, axis=2) if colour else bg
