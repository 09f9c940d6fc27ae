"""The named synthetic scenes: layouts and motions, randomised from the seed.

Units are metres; the focal length is the image width in pixels, so at the
nominal depth of 4 m the view is 4 m wide and 1 m is width/4 pixels. Motions
are smooth: rotations of 0.2-0.6 degrees per frame, speeds of 1-3 px/frame
at 640 x 480, so a KLT tracker and a subspace segmenter can do well.
"""
from dataclasses import dataclass

import numpy as np

from ms_ros.synth.geometry import Camera, SmoothMotion, random_rotation, rodrigues
from ms_ros.synth.scene import Body, Scene, box_faces, plane_faces, smooth_background


@dataclass(frozen=True)
class SceneSpec:
    name: str
    description: str
    camera_model: str
    build: object


SCENES = {}


def _scene(name, description, camera_model):
    def register(fn):
        SCENES[name] = SceneSpec(name, description, camera_model, fn)
        return fn
    return register


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _colour(rng, ctx):
    """A saturated random tint for rgb8 scenes, None for mono8."""
    if not ctx.colour:
        return None
    c = rng.uniform(0.15, 1.0, size=3)
    c[rng.integers(3)] = 1.0
    return c


@dataclass
class _Ctx:
    camera: Camera
    colour: bool

    def density(self, depth):
        """Texels per metre: about one texel per pixel at that depth."""
        return max(self.camera.f / depth, 24.0)


def _oblique_rotation(rng, min_angle_deg=30.0):
    """A random box orientation whose faces all make min_angle_deg or more with the line of sight.

    A box seen face-on shows one face: a plane, whose tilt an affine camera sees only to second
    order (C-K section 8). The box scenes are about bodies in general 3-D motion; the degenerate
    shapes have their own scene (planar-linear).
    """
    while True:
        R0 = random_rotation(rng)
        # The camera's optical axis in the box's frame against each face normal (the box axes).
        if np.max(np.abs(R0[2])) <= np.cos(np.radians(min_angle_deg)):
            return R0


def _box_body(rng, ctx, name, size, x0, rot_speed, drift, wobble, kind=None, R0=None, period=None):
    """A textured box with smooth 3-D motion: rot_speed rad/frame about a random axis."""
    kind = kind or ('blobs', 'checker', 'noise')[int(rng.integers(3))]
    motion = SmoothMotion(
        R0=_oblique_rotation(rng) if R0 is None else R0, x0=np.asarray(x0, dtype=float),
        w=rot_speed * _unit(rng), a=0.15 * _unit(rng), v=np.asarray(drift, dtype=float),
        b=np.asarray(wobble, dtype=float) * rng.uniform(0.7, 1.0, size=3),
        period=float(period or rng.uniform(100, 160)), phase=float(rng.uniform(0, 2 * np.pi)))
    faces = box_faces(rng, size, ctx.density(x0[2]), kind, _colour(rng, ctx))
    return Body(name, motion, faces=faces)


def _backdrop(rng, ctx):
    return smooth_background(rng, ctx.camera, colour=ctx.colour)


@_scene('two-bodies', 'two textured boxes, independent full 3-D motions, static camera',
        'weak-perspective')
def _two_bodies(rng, ctx):
    j = lambda s: rng.uniform(-s, s)  # noqa: E731
    bodies = [
        _box_body(rng, ctx, 'box-a', (1.0, 0.85, 0.8), (-0.95 + j(0.05), j(0.15), 4.2),
                  0.007, (0.0, 0.002 * np.sign(j(1)), 0.004), (0.15, 0.2, 0.3)),
        _box_body(rng, ctx, 'box-b', (0.85, 1.0, 0.8), (0.95 + j(0.05), j(0.15), 3.9),
                  0.006, (0.0, -0.002 * np.sign(j(1)), -0.004), (0.15, 0.2, 0.3)),
    ]
    return bodies, None, _backdrop(rng, ctx)


@_scene('three-bodies', 'three textured boxes, independent full 3-D motions, static camera',
        'weak-perspective')
def _three_bodies(rng, ctx):
    j = lambda s: rng.uniform(-s, s)  # noqa: E731
    bodies = [
        _box_body(rng, ctx, 'box-a', (0.8, 0.75, 0.7), (-1.3, -0.55 + j(0.1), 4.3),
                  0.007, (0.001, 0.0, 0.0), (0.1, 0.15, 0.25)),
        _box_body(rng, ctx, 'box-b', (0.75, 0.8, 0.7), (0.0 + j(0.1), 0.55, 4.0),
                  0.006, (0.0, -0.001, 0.0), (0.15, 0.1, 0.25)),
        _box_body(rng, ctx, 'box-c', (0.8, 0.8, 0.7), (1.3, -0.5 + j(0.1), 3.8),
                  0.008, (-0.001, 0.0, 0.0), (0.1, 0.15, 0.25)),
    ]
    return bodies, None, _backdrop(rng, ctx)


@_scene('planar-linear', 'a planar body (rank 3) and a thin rod (linear-ish, rank 2), '
        'Costeira-Kanade section 8', 'orthographic')
def _planar_linear(rng, ctx):
    x0 = np.array([-0.85, 0.0, 4.0])
    plane = Body('plane', SmoothMotion(
        R0=rodrigues([0.3 * rng.uniform(-1, 1), 0.3 * rng.uniform(-1, 1), 0.0]), x0=x0,
        w=np.array([0.004, -0.005, 0.003]) * rng.choice([-1, 1], size=3),
        a=np.array([0.1, 0.1, 0.0]), b=np.array([0.12, 0.2, 0.2]), period=140.0,
        phase=float(rng.uniform(0, 6.3))),
        faces=plane_faces(rng, 1.3, 1.1, ctx.density(x0[2]), 'blobs', _colour(rng, ctx)))
    x1 = np.array([1.05, 0.0, 3.9])
    rod = Body('rod', SmoothMotion(
        R0=rodrigues([0.0, 0.0, np.pi / 2 + rng.uniform(-0.3, 0.3)]), x0=x1,
        w=np.array([0.003, 0.004, 0.006]) * rng.choice([-1, 1], size=3),
        a=np.array([0.05, 0.1, 0.1]), b=np.array([0.1, 0.15, 0.2]), period=120.0,
        phase=float(rng.uniform(0, 6.3))),
        faces=box_faces(rng, (1.9, 0.22, 0.22), ctx.density(x1[2]), 'noise', _colour(rng, ctx)))
    return [plane, rod], None, _backdrop(rng, ctx)


@_scene('moving-camera', 'camera pans and translates over a textured static background '
        '(object 0) with two independently moving boxes', 'weak-perspective')
def _moving_camera(rng, ctx):
    zb = 7.0
    background = Body('background', SmoothMotion(R0=np.eye(3), x0=np.array([0.0, 0.0, zb])),
                      faces=plane_faces(rng, 12.0, 9.0, ctx.density(zb), 'blobs',
                                        _colour(rng, ctx), scale=zb / 4.0))
    # Softer than the boxes, so that a person can tell them apart; still corner-rich.
    tex = background.faces[0].texture
    tex[...] = 128 + 0.65 * (tex - 128)
    j = lambda s: rng.uniform(-s, s)  # noqa: E731
    bodies = [
        background,
        _box_body(rng, ctx, 'box-a', (0.9, 0.8, 0.8), (-0.9 + j(0.1), 0.3 + j(0.1), 3.9),
                  0.006, (0.0, -0.002, 0.0), (0.1, 0.15, 0.2)),
        _box_body(rng, ctx, 'box-b', (0.8, 0.9, 0.8), (0.9 + j(0.1), -0.3 + j(0.1), 3.6),
                  0.007, (0.0, 0.002, 0.0), (0.1, 0.15, 0.2)),
    ]
    # The camera follows the boxes' mean drift while the background slides by.
    s = rng.choice([-1, 1])
    for box in bodies[1:]:
        box.motion.v = box.motion.v + np.array([s * 0.006, 0.0, 0.0])
    camera_motion = SmoothMotion(R0=np.eye(3), x0=np.zeros(3), w=np.array([0.0, s * 0.001, 0.0]),
                                 v=np.array([s * 0.006, 0.0, 0.001]),
                                 b=np.array([0.0, 0.1, 0.0]), period=150.0)
    return bodies, camera_motion, None


@_scene('enter-leave', 'three boxes: one enters the view, one leaves it, they partly occlude',
        'weak-perspective')
def _enter_leave(rng, ctx):
    j = lambda s: rng.uniform(-s, s)  # noqa: E731
    bodies = [
        _box_body(rng, ctx, 'entering', (0.85, 0.8, 0.75), (-2.55, -0.75 + j(0.05), 4.4),
                  0.006, (0.026, 0.0, 0.0), (0.0, 0.1, 0.1)),
        _box_body(rng, ctx, 'staying', (0.9, 0.9, 0.8), (-0.2 + j(0.1), 0.0, 4.0),
                  0.006, (0.0, 0.0, 0.0), (0.15, 0.1, 0.2)),
        _box_body(rng, ctx, 'leaving', (0.8, 0.85, 0.75), (1.05, 0.75 + j(0.05), 3.6),
                  0.006, (0.02, 0.0, 0.0), (0.0, 0.1, 0.1)),
    ]
    return bodies, None, _backdrop(rng, ctx)


@_scene('occlusion', 'a near box passes in front of a far one (partial occlusion)',
        'weak-perspective')
def _occlusion(rng, ctx):
    bodies = [
        _box_body(rng, ctx, 'far', (1.2, 1.1, 1.0), (0.0, 0.1 * rng.uniform(-1, 1), 4.6),
                  0.005, (0.0, 0.0, 0.0), (0.1, 0.1, 0.1)),
        _box_body(rng, ctx, 'near', (0.7, 0.75, 0.7), (-1.25, 0.35, 3.0),
                  0.007, (0.02, -0.003, 0.0), (0.0, 0.05, 0.1)),
    ]
    return bodies, None, _backdrop(rng, ctx)


@_scene('perspective-closeup', 'two boxes close to a pinhole camera: strong perspective, '
        'the affine model is only approximate', 'pinhole')
def _perspective_closeup(rng, ctx):
    j = lambda s: rng.uniform(-s, s)  # noqa: E731
    bodies = [
        _box_body(rng, ctx, 'box-a', (0.6, 0.55, 0.6), (-0.47, j(0.05), 1.75),
                  0.008, (0.0, 0.0, 0.002), (0.04, 0.06, 0.1)),
        _box_body(rng, ctx, 'box-b', (0.55, 0.6, 0.6), (0.5, j(0.05), 2.0),
                  0.008, (0.0, 0.0, -0.002), (0.04, 0.06, 0.1)),
    ]
    return bodies, None, _backdrop(rng, ctx)


@_scene('transparent', 'three intermingled transparent point clouds (one planar) drawn '
        'additively, Costeira-Kanade section 6.1', 'orthographic')
def _transparent(rng, ctx):
    # The paper's 118 points: 33 on the plane (the nearest), 49 and 36 on the two clouds.
    specs = [('planar', 3.5, (2.8, 2.1, 0.0), 33),
             ('cloud-a', 4.2, (2.9, 2.2, 1.3), 49),
             ('cloud-b', 4.9, (3.0, 2.2, 1.3), 36)]
    bodies = []
    for name, z, extent, n in specs:
        pts = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array(extent)
        pts -= pts.mean(axis=0)
        motion = SmoothMotion(
            R0=rodrigues(0.2 * rng.uniform(-1, 1, 3)),
            x0=np.array([*(0.1 * rng.uniform(-1, 1, 2)), z]),
            w=0.01 * _unit(rng), a=0.08 * _unit(rng), v=0.004 * np.append(_unit(rng)[:2], 0),
            b=0.25 * _unit(rng) * np.array([1, 1, 0.3]), period=float(rng.uniform(80, 120)),
            phase=float(rng.uniform(0, 6.3)))
        bodies.append(Body(name, motion, points=pts, amplitudes=rng.uniform(110, 200, size=n)))
    return bodies, None, np.float32(18.0)


def build_scene(name, seed=0, width=640, height=480, camera_model=None, colour=False,
                noise_sigma=2.0):
    """The named scene, fully determined by its arguments."""
    if name not in SCENES:
        raise KeyError(f'unknown scene {name!r} (known: {", ".join(SCENES)})')
    spec = SCENES[name]
    camera = Camera(int(width), int(height), f=float(width),
                    model=camera_model or spec.camera_model, depth0=4.0)
    rng = np.random.default_rng([int(seed), sum(map(ord, name))])
    bodies, camera_motion, background = spec.build(rng, _Ctx(camera, colour))
    return Scene(name, camera, bodies, camera_motion=camera_motion, background=background,
                 noise_sigma=noise_sigma, colour=colour, seed=int(seed),
                 spot_sigma=max(1.8 * width / 640, 1.0))
