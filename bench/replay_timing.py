"""Replay the timing of a real-time run offline, to debug what only real time shows.

    .venv/bin/python bench/replay_timing.py record SCENE SEED [--images] [--runs 3] [--dir DIR]
    .venv/bin/python bench/replay_timing.py replay SCENE SEED TIMING [--images] [--no-behind]

At real time a run's scores move from one run to the next (enter-leave feature tracks seed
240: its third box's 30-frame error 3.3 or 8.8 deg), with when each batch fit lands and on
which frames the segmenter is behind the camera (posed without a refit, OnlineSegmenter.process
behind=True). `record` writes the scene's bag with ms-synth, replays it at rate 1 with ms-replay,
and logs both from inside the segmenter's process (timing_hook/sitecustomize.py); `replay` feeds
the same scene's tracks (ms-synth's generator, as offline_scenes.py does) to an OnlineSegmenter
whose fits land on the recorded frames and whose frames are behind as recorded, frames the
node never saw left out: the real-time run's numbers, repeatable (the same on 20 runs of 10 bags
as the runs recorded), to bisect and debug in line.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys

import threadpoolctl

from ms_ros.core.online import OnlineSegmenter
from ms_ros.core.replay_scoring import score_replay
from ms_ros.synth.frames import feature_frames, klt_frames
from ms_ros.synth.scenes import build_scene

from offline_scenes import FRAME_NS, LaggedFitSegmenter, replay_frame, segmenter_camera

BIN = pathlib.Path(sys.executable).parent
HOOK = pathlib.Path(__file__).with_name('timing_hook')


def read_timing(path):
    """({frame index: behind}, {frame a fit saw: frame it was adopted on}) of a timing log."""
    processed, adopted = [], {}
    for line in pathlib.Path(path).read_text().splitlines():
        fields = line.split()
        if fields[1] == 'P':
            processed.append((int(fields[2]), bool(int(fields[3]))))
        elif fields[1] == 'A':
            adopted[int(fields[3])] = int(fields[2])
    stamp0 = processed[0][0]
    return {round((s - stamp0) / FRAME_NS): b for s, b in processed}, adopted


class TimedSegmenter(LaggedFitSegmenter):
    """A LaggedFitSegmenter whose fit of a frame is adopted on the frame the recorded run
    adopted it on (3 frames later for a fit it never started), and which waits for its first
    fit as the node does (OnlineSegmenter.process)."""

    def __init__(self, adopted, **kwargs):
        super().__init__(3, **kwargs)
        self.adopted = adopted
        self.unrecorded = set()

    def adoption_frame(self, started):
        if started not in self.adopted:
            self.unrecorded.add(started)
        return self.adopted.get(started, started + self.fit_lag)

    def _collect(self, wait=False):
        if wait and self._pending is not None:
            return OnlineSegmenter._collect(self, wait=True)
        return super()._collect(wait)


def replay(scene_name, seed, timing, images=False, behind=True):
    """score_replay of the scene with a recorded run's timing; and the fits it had not recorded."""
    behind_of, adopted = read_timing(timing)
    scene = build_scene(scene_name, seed=seed)
    seg = TimedSegmenter(adopted, camera_model=segmenter_camera(scene))
    frames = []
    for k, (ids, u, v, sigma, labels) in enumerate(klt_frames(scene, 90) if images else feature_frames(scene, 90)):
        if k not in behind_of:
            continue
        res = seg.process(ids, u, v, sigma, stamp=(k + 1) * FRAME_NS, behind=behind and behind_of[k])
        if res is not None:
            frames.append(replay_frame(k, ids, labels, res, scene))
    seg.close()
    return score_replay(frames), len(seg.unrecorded)


def record(scene_name, seed, images, runs, workdir):
    workdir.mkdir(parents=True, exist_ok=True)
    bag = workdir / f'{scene_name}_{seed}_{"images" if images else "features"}'
    subprocess.run([BIN / 'ms-synth', scene_name, '--seed', str(seed), '--out', str(bag), '--force']
                   + ([] if images else ['--features']), check=True, capture_output=True)
    for run in range(1, runs + 1):
        log = bag.with_name(f'{bag.name}.timing{run}')
        log.unlink(missing_ok=True)
        env = dict(os.environ, MS_ROS_TIMING_LOG=str(log),
                   PYTHONPATH=os.pathsep.join(filter(None, [str(HOOK), os.environ.get('PYTHONPATH')])))
        res = subprocess.run([BIN / 'ms-replay', str(bag), '--rate', '1', '--json', '--out', str(bag) + '_replay',
                              '--domain-id', str(100 + os.getpid() % 100)], capture_output=True, text=True, env=env)
        report = json.loads(res.stdout.strip().splitlines()[-1])
        print(f'{log}  {summary(report)}', flush=True)


def summary(s):
    poses = '/'.join(f'{o["median"]:.1f}' for o in s['pose_error_deg']['per_object'])
    return (f'frames {s["frames_scored"]}  mis {100 * s["misclassification"]:.2f} %  switches {s["id_switches"]}'
            f'  pose per object {poses} deg')


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest='command', required=True)
    rec = sub.add_parser('record', help='replay a scene at real time, logging its timing')
    rep = sub.add_parser('replay', help='run a scene offline with a recorded timing')
    for p in (rec, rep):
        p.add_argument('scene')
        p.add_argument('seed', type=int)
        p.add_argument('--images', action='store_true', help='the image bag (KLT tracks), not feature tracks')
    rec.add_argument('--runs', type=int, default=3)
    rec.add_argument('--dir', default='out/replay_timing', type=pathlib.Path)
    rep.add_argument('timing', help='a log record wrote')
    rep.add_argument('--no-behind', action='store_true', help='no frame behind (the fits still land as recorded)')
    args = ap.parse_args(argv)
    if args.command == 'record':
        record(args.scene, args.seed, args.images, args.runs, args.dir)
        return
    threadpoolctl.threadpool_limits(1)
    s, unrecorded = replay(args.scene, args.seed, args.timing, args.images, not args.no_behind)
    print(f'{args.timing}  {summary(s)}  (fits not in the log: {unrecorded})')


if __name__ == '__main__':
    main()
