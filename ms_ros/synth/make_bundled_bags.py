"""`make bags`: regenerate every bag in bags/ from its seed, and bags/README.md with the commands.

`--check` rebuilds them in a temporary directory and compares bytes with the
committed ones instead (exit 1 on any difference).
"""
import argparse
import filecmp
import shlex
import sys
import tempfile
from pathlib import Path

from ms_ros.cli.synth import main as synth_main

REPO = Path(__file__).resolve().parents[2]
BAGS_DIR = REPO / 'bags'

# (directory name under bags/, ms-synth arguments, what it is for)
BUNDLED = [
    ('two_bodies', 'two-bodies --seed 1 --frames 60 --width 320 --height 240 --noise 1 '
     '--zstd-level 19',
     'the default demo: two textured boxes in independent 3-D motion, weak perspective, '
     'static camera; images, camera info, true mask and poses'),
    ('enter_leave', 'enter-leave --seed 1 --frames 60 --width 320 --height 240 --noise 1 '
     '--zstd-level 19',
     'three boxes, one entering and one leaving the view, with partial occlusion: '
     'features come and go, object ids must stay stable'),
    ('three_bodies_features', 'three-bodies --seed 1 --frames 90 --features --zstd-level 19',
     'features only (640 x 480 pixel coordinates): drives the segmentation node without '
     'a tracker; /features, /ground_truth/labels and poses'),
    ('transparent_features', 'transparent --seed 1 --frames 100 --features --zstd-level 19',
     'the three intermingled transparent objects of Costeira & Kanade section 6.1 '
     '(its 118 points: 33 on a plane, 49 and 36), features only, orthographic, 100 frames'),
]

README_HEAD = """# Bundled bags

Small rosbag2 recordings (one zstd-compressed `.mcap` plus `metadata.yaml` each) of
synthetic scenes, with ground truth. Every one is reproducible byte for byte from
its seed: `make bags` regenerates them all (and this file);
`python -m ms_ros.synth.make_bundled_bags --check` verifies them.

Topics of an image bag: `/camera/image_raw` (mono8), `/camera/camera_info`,
`/ground_truth/mask` (mono8 true object id per pixel, 255 = no object),
`/ground_truth/poses` (PoseArray, pose k = object k, camera optical frame).
A feature bag has `/features` (id, u, v, sigma), `/ground_truth/labels`
(id, u, v, label), `/ground_truth/poses` and `/camera/camera_info`.
All topics of a frame share one stamp: 1,700,000,000 s + k/30 s.
Scene, seed, camera model and object names are in `custom_data` of `metadata.yaml`.
`ms-synth` below is the console script; `python -m ms_ros.cli.synth` is the same.

| bag | size | content | command |
|---|---|---|---|
"""


def _build(dest):
    """Write every bundled bag under dest; returns {name: size in bytes}."""
    sizes = {}
    for name, args, _ in BUNDLED:
        out = dest / name
        argv = shlex.split(args) + ['--out', str(out), '--force']
        if synth_main(argv) != 0:
            raise SystemExit(f'ms-synth failed for {name}')
        sizes[name] = sum(f.stat().st_size for f in out.iterdir())
    return sizes


def _readme(sizes):
    rows = [f'| `{name}/` | {sizes[name] / 1e6:.2f} MB | {text} | '
            f'`ms-synth {args} --out bags/{name}` |' for name, args, text in BUNDLED]
    total = sum(sizes.values()) / 1e6
    return README_HEAD + '\n'.join(rows) + f'\n\nTotal: {total:.2f} MB.\n'


def main(argv=None):
    p = argparse.ArgumentParser(prog='make_bundled_bags', description=__doc__)
    p.add_argument('--check', action='store_true', help='compare with the committed bags')
    args = p.parse_args(argv)
    if not args.check:
        BAGS_DIR.mkdir(exist_ok=True)
        sizes = _build(BAGS_DIR)
        (BAGS_DIR / 'README.md').write_text(_readme(sizes))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        _build(Path(tmp))
        bad = []
        for name, _, _ in BUNDLED:
            for f in (Path(tmp) / name).iterdir():
                committed = BAGS_DIR / name / f.name
                if not committed.exists() or not filecmp.cmp(f, committed, shallow=False):
                    bad.append(str(committed.relative_to(REPO)))
    if bad:
        print('bags differ from their seed: ' + ', '.join(bad), file=sys.stderr)
        return 1
    print('all bundled bags match their seeds')
    return 0


if __name__ == '__main__':
    sys.exit(main())
