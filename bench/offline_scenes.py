"""Scene check over many seeds in seconds: feature tracks straight into OnlineSegmenter.

    .venv/bin/python bench/offline_scenes.py [--seeds 1 2 3 4 5 6 7 8 9 11] [--scenes NAME ...]
                                             [--images] [--param NAME=VALUE ...]
                                             [--tracker NAME=VALUE ...] [--fit-lag N]
                                             [--drop runs:A-B,C-D | --drop random:P]

The acceptance run (bench/acceptance.py) replays bags in real time through the nodes, and its
numbers move by a few runs out of 32 from one run to the next with the machine's load. This
one feeds each scene's synthetic feature tracks (ms-synth --features, the same generator) to
the segmenter in line (fits in line, no DDS, no clock), so the same code gives the same
numbers, and many seeds take minutes: the check to run before and after a change. --images
renders each frame and tracks it with the KLT tracker instead (the image bags' pipeline, truth
from the id mask), about three times slower: the rod of planar-linear and enter-leave's model
order behave differently on KLT tracks. --fit-lag N models real time without its noise: each
batch fit runs beside the frames and is adopted exactly N frames after the frame whose window
it saw (on two cores at 30 Hz a fit lands every 2-3 frames), where in line every frame has its
own. --drop loses frames before the tracker (and the segmenter), as a stream does when its
consumer falls behind: runs of frames (runs:30-39,55-64) or each frame with a probability
(random:0.3). Judged on the acceptance targets; writes bench/offline_scenes.json.
"""
import argparse
import json
import pathlib

import numpy as np
import threadpoolctl
import yaml

from ms_ros.core.online import OnlineSegmenter
from ms_ros.core.replay_scoring import ReplayFrame, score_replay
from ms_ros.synth.frames import feature_frames, klt_frames
from ms_ros.synth.scenes import SCENES, build_scene

TARGETS = {'misclassification': 0.03, 'switches_per_100': 1.0, 'pose_deg': 3.0}
FRAME_NS = 33_333_333


class LaggedFitSegmenter(OnlineSegmenter):
    """An OnlineSegmenter whose background fit (a thread) is adopted exactly `fit_lag` frames
    after it was started, whatever the fit took: the timing of real time, made repeatable."""

    def __init__(self, fit_lag, **kwargs):
        super().__init__(background='thread', **kwargs)
        self.fit_lag = int(fit_lag)

    def _collect(self, wait=False):
        if self._pending is None:
            return False
        started = self._pending[1][5]        # the frame whose window the fit saw (_segment's meta)
        if self._frames < self.adoption_frame(started):
            return False
        return super()._collect(wait=True)

    def adoption_frame(self, started):
        """The frame (OnlineSegmenter._frames) on which the fit of frame `started` is adopted."""
        return started + self.fit_lag


def segmenter_camera(scene):
    """The OnlineSegmenter camera_model of a scene's camera."""
    return {'pinhole': 'perspective'}.get(scene.camera.model, scene.camera.model)


def replay_frame(k, ids, labels, result, scene):
    """ReplayFrame of frame k's FrameLabels `result`, truth from the tracker's `labels` of `ids`."""
    truth = dict(zip(ids.tolist(), labels.tolist()))
    return ReplayFrame((k + 1) * FRAME_NS, result.labels, np.array([truth[i] for i in result.ids.tolist()]),
                       dict(zip(result.object_ids.tolist(), result.rotations)), scene.poses(k)[0])


def dropped_frames(spec, seed):
    """keep(k) of a --drop spec: 'runs:A-B,C-D' drops frames A..B and C..D (inclusive),
    'random:P' each frame from the 15th on with probability P (seeded by the scene's seed);
    None for no spec."""
    if not spec:
        return None
    kind, _, arg = spec.partition(':')
    if kind == 'runs':
        runs = [tuple(int(x) for x in r.split('-')) for r in arg.split(',') if r]
        return lambda k: not any(a <= k <= b for a, b in runs)
    if kind == 'random':
        p = float(arg)
        lost = np.random.default_rng([seed, 0xD20F]).random(10_000) < p
        return lambda k: k < 15 or not lost[k]
    raise ValueError(f"--drop wants runs:A-B,... or random:P, got {spec!r}")


def run_scene(name, seed, frames=90, params=None, images=False, tracker=None, fit_lag=0, drop=None):
    """Scores of one scene and seed (score_replay), with the camera model judged on; params:
    OnlineSegmenter keyword arguments; images: through the KLT tracker, made with the keyword
    arguments `tracker`; fit_lag > 0: fits adopted that many frames late (LaggedFitSegmenter);
    drop: a --drop spec (dropped_frames), frames lost before the tracker."""
    scene = build_scene(name, seed=seed)
    keep = dropped_frames(drop, seed)
    camera = segmenter_camera(scene)
    if fit_lag > 0:
        seg = LaggedFitSegmenter(fit_lag, camera_model=camera, **(params or {}))
    else:
        seg = OnlineSegmenter(background='off', camera_model=camera, **(params or {}))
    out = []
    source = (klt_frames(scene, frames, keep=keep, **(tracker or {})) if images
              else feature_frames(scene, frames, keep=keep))
    for k, item in enumerate(source):
        if item is None:                     # lost before the tracker (--drop)
            continue
        ids, u, v, sigma, labels = item
        res = seg.process(ids, u, v, sigma, stamp=(k + 1) * FRAME_NS)
        if res is not None:
            out.append(replay_frame(k, ids, labels, res, scene))
    seg.close()
    return score_replay(out), camera


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3, 4, 5, 6, 7, 8, 9, 11])
    ap.add_argument('--scenes', nargs='+', default=list(SCENES), choices=list(SCENES))
    ap.add_argument('--out', default=str(pathlib.Path(__file__).with_name('offline_scenes.json')))
    ap.add_argument('--images', action='store_true', help='render the frames and track them with KLT')
    ap.add_argument('--fit-lag', type=int, default=0, metavar='N',
                    help='adopt each batch fit N frames after the frame it saw (real-time timing); 0 = in line')
    ap.add_argument('--drop', metavar='SPEC',
                    help='frames lost before the tracker: runs:A-B,C-D or random:P (a stream that drops frames)')
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='an OnlineSegmenter argument for an A/B run (VALUE read as YAML), repeatable')
    ap.add_argument('--tracker', action='append', default=[], metavar='NAME=VALUE',
                    help='a KLTTracker argument for an A/B run of --images, repeatable')
    args = ap.parse_args(argv)

    def keywords(items, option):
        out = {}
        for item in items:
            key, sep, value = item.partition('=')
            if not sep:
                ap.error(f'{option} wants NAME=VALUE, got {item!r}')
            out[key] = yaml.safe_load(value)
        return out
    params = keywords(args.param, '--param')
    tracker = keywords(args.tracker, '--tracker')
    threadpoolctl.threadpool_limits(1)
    rows = []
    for name in args.scenes:
        for seed in args.seeds:
            s, camera = run_scene(name, seed, params=params, images=args.images, tracker=tracker,
                                  fit_lag=args.fit_lag, drop=args.drop)
            per_object = [o['median'] for o in s['pose_error_deg']['per_object']]
            pose = max(per_object) if per_object else None
            row = {'scene': name, 'seed': seed, 'camera': camera, 'misclassification': s['misclassification'],
                   'switches_per_100': 100.0 * s['id_switches'] / max(s['frames_scored'], 1),
                   'pose_deg': pose, 'pose_deg_per_object': per_object}
            # Poses are judged on affine cameras only, as in bench/acceptance.py.
            row['pass'] = (row['misclassification'] is not None
                           and row['misclassification'] <= TARGETS['misclassification']
                           and row['switches_per_100'] <= TARGETS['switches_per_100']
                           and (camera == 'perspective' or (pose is not None and pose <= TARGETS['pose_deg'])))
            rows.append(row)
            poses = '/'.join(f'{p:.1f}' for p in per_object)
            print(f'{name:20s} seed {seed:3d}  mis {100 * row["misclassification"]:6.2f} %  switches/100 '
                  f'{row["switches_per_100"]:5.2f}  pose per object {poses:>16s} deg  '
                  f'{"pass" if row["pass"] else "FAIL"}', flush=True)
    passed = sum(r['pass'] for r in rows)
    print(f'{passed}/{len(rows)} pass')
    pathlib.Path(args.out).write_text(json.dumps({'targets': TARGETS, 'params': params, 'tracker': tracker,
                                                  'images': args.images, 'drop': args.drop, 'rows': rows},
                                                 indent=1))


if __name__ == '__main__':
    main()
