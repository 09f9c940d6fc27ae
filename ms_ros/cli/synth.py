"""ms-synth: write a synthetic scene (images or features, plus ground truth) as a rosbag2 bag."""
import argparse
import shutil
import sys
import time
from pathlib import Path

from ms_ros.synth.geometry import CAMERA_MODELS

PROG = 'ms-synth'


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line, exit 2: the DESIGN.md contract for bad input.
        self.exit(2, f'{PROG}: error: {message}\n')


def _parser():
    p = _Parser(prog=PROG, description=__doc__)
    p.add_argument('scene', nargs='?', help='scene name (see --list)')
    p.add_argument('--list', action='store_true', help='list the scenes and exit')
    p.add_argument('--seed', type=int, default=0, help='random seed (same seed, same bag)')
    p.add_argument('--out', help='output bag directory (must not exist unless --force)')
    p.add_argument('--frames', type=int, default=90, help='number of frames (30 Hz)')
    p.add_argument('--width', type=int, default=640)
    p.add_argument('--height', type=int, default=480)
    p.add_argument('--camera', choices=CAMERA_MODELS, help="camera model (default: the scene's)")
    p.add_argument('--encoding', choices=('mono8', 'rgb8'), default='mono8')
    p.add_argument('--noise', type=float, default=2.0, help='image noise std, grey levels')
    p.add_argument('--features', action='store_true',
                   help='write /features + /ground_truth/labels instead of images')
    p.add_argument('--drop-rate', type=float, default=0.01,
                   help='features bag: chance per frame that a track is lost')
    p.add_argument('--zstd-level', type=int, default=3,
                   help='mcap chunk compression level, 1..22 (19 for committed bags)')
    p.add_argument('--force', action='store_true', help='replace an existing bag at --out')
    return p


def _check(args):
    """Problem with the arguments as one line, or None."""
    if not args.out:
        return 'the following argument is required: --out'
    if args.frames < 2:
        return f'--frames must be at least 2, got {args.frames}'
    if not (32 <= args.width <= 4096 and 32 <= args.height <= 4096):
        return f'image size {args.width}x{args.height} out of range (32..4096)'
    if not args.noise >= 0:
        return f'--noise must be >= 0, got {args.noise}'
    if not 0 <= args.drop_rate < 1:
        return f'--drop-rate must be in [0, 1), got {args.drop_rate}'
    if not 1 <= args.zstd_level <= 22:
        return f'--zstd-level must be in 1..22, got {args.zstd_level}'
    return None


def _is_bag_dir(path):
    """Only ever delete what looks like a bag we could have written."""
    return path.is_dir() and all(
        f.is_file() and (f.name == 'metadata.yaml' or f.suffix == '.mcap') for f in path.iterdir())


class _Progress:
    """A progress bar on stderr with rate and time left, only when stderr is a terminal."""

    def __init__(self, label):
        self.label = label
        self.t0 = time.monotonic()
        self.enabled = sys.stderr.isatty()

    def __call__(self, done, total):
        if not self.enabled:
            return
        dt = max(time.monotonic() - self.t0, 1e-6)
        rate = done / dt
        left = (total - done) / rate if rate > 0 else 0
        bar = '#' * int(30 * done / total)
        sys.stderr.write(f'\r{self.label} [{bar:<30}] {done}/{total} '
                         f'{rate:5.1f} fr/s {left:4.0f} s left')
        if done == total:
            sys.stderr.write('\n')
        sys.stderr.flush()


def main(argv=None):
    args = _parser().parse_args(argv)
    from ms_ros.synth.scenes import SCENES, build_scene
    if args.list:
        width = max(len(n) for n in SCENES)
        for spec in SCENES.values():
            print(f'{spec.name:<{width}}  [{spec.camera_model}] {spec.description}')
        return 0
    if not args.scene:
        print(f'{PROG}: error: give a SCENE (see {PROG} --list)', file=sys.stderr)
        return 2
    if args.scene not in SCENES:
        print(f'{PROG}: error: unknown scene {args.scene!r} (known: {", ".join(SCENES)})',
              file=sys.stderr)
        return 2
    problem = _check(args)
    if problem:
        print(f'{PROG}: error: {problem}', file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists():
        if not args.force:
            print(f'{PROG}: error: {out} exists (use --force to replace it)', file=sys.stderr)
            return 2
        if not _is_bag_dir(out):
            print(f'{PROG}: error: {out} exists and is not a bag directory; not replacing it',
                  file=sys.stderr)
            return 2
        shutil.rmtree(out)

    from ms_ros.synth.bags import write_feature_bag, write_image_bag
    scene = build_scene(args.scene, seed=args.seed, width=args.width, height=args.height,
                        camera_model=args.camera, colour=args.encoding == 'rgb8',
                        noise_sigma=args.noise)
    write = write_feature_bag if args.features else write_image_bag
    extra = {'zstd_level': args.zstd_level}
    if args.features:
        extra['drop_rate'] = args.drop_rate
    try:
        write(scene, out, args.frames, progress=_Progress(args.scene), **extra)
    except OSError as exc:
        print(f'{PROG}: error: cannot write {out}: {exc.strerror or exc}', file=sys.stderr)
        return 2
    except BaseException:
        if _is_bag_dir(out):
            shutil.rmtree(out)
        raise
    size = sum(f.stat().st_size for f in out.iterdir())
    kind = 'features' if args.features else f'{args.width}x{args.height} {scene.encoding}'
    print(f'{out}: {args.scene} seed {args.seed}, {args.frames} frames, {kind}, '
          f'{scene.n_objects} objects, {size / 1e6:.2f} MB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
