"""Scene acceptance: every ms-synth scene, fresh seeds, replayed in real time through the nodes.

    .venv/bin/python bench/acceptance.py [--seeds 7 11] [--kinds images features] [--rate 1]

For each scene x seed x kind (image bag through tracker + segmenter, or features bag through
the segmenter alone) it writes the bag with ms-synth, replays it with `ms-replay --rate R --json`
on a private ROS domain, and prints mean misclassification, id switches per 100 label frames
and the median 30-frame relative rotation error of each object (judged on the worst object:
the target is on each object's pose); writes bench/acceptance.json.

Each row also shows how many label frames were scored, the image -> labels latency p50, and
a CPU probe timed just before the replay (a fixed single-threaded SVD loop, in ms): this
machine's speed moves about 2x from minute to minute, and a run that fell behind the camera
(few frames, latency of several frames) tells of the machine as much as of the code.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
import threadpoolctl

BIN = pathlib.Path(sys.executable).parent
TARGETS = {'misclassification': 0.03, 'switches_per_100': 1.0, 'pose_deg': 3.0}
# The pose target applies to affine cameras; pinhole close-ups are reported, not judged.
AFFINE_CAMERAS = {'orthographic', 'weak-perspective'}


def scenes():
    out = subprocess.run([BIN / 'ms-synth', '--list'], capture_output=True, text=True, check=True).stdout
    rows = [line.split(None, 2) for line in out.splitlines() if line.strip()]
    return [(name, camera.strip('[]')) for name, camera, _ in rows]


def cpu_probe():
    """Milliseconds of a fixed single-threaded workload (20 SVDs of a 200 x 200 matrix)."""
    a = np.random.default_rng(0).random((200, 200))
    with threadpoolctl.threadpool_limits(1):
        t = time.perf_counter()
        for _ in range(20):
            np.linalg.svd(a)
        return 1e3 * (time.perf_counter() - t)


def run_one(scene, camera, seed, kind, rate, workdir, domain, executor=None):
    bag = workdir / f'{scene}_{seed}_{kind}'
    cmd = [BIN / 'ms-synth', scene, '--seed', str(seed), '--out', str(bag), '--force']
    if kind == 'features':
        cmd.append('--features')
    subprocess.run(cmd, check=True, capture_output=True)
    probe = cpu_probe()
    res = subprocess.run([BIN / 'ms-replay', str(bag), '--rate', str(rate), '--json',
                          '--domain-id', str(domain), '--out', str(bag) + '_replay']
                         + (['--executor', executor] if executor else []),
                         capture_output=True, text=True)
    if res.returncode != 0:
        return {'scene': scene, 'seed': seed, 'kind': kind, 'error': res.stderr.strip()[-300:]}
    report = json.loads(res.stdout.strip().splitlines()[-1])
    frames = report.get('frames_scored') or 0
    pose_report = report.get('pose_error_deg') or {}
    per_object = [o['median'] for o in pose_report.get('per_object') or [] if o.get('n')]
    pose = max(per_object) if per_object else None
    row = {'scene': scene, 'camera': camera, 'seed': seed, 'kind': kind,
           'misclassification': report.get('misclassification'),
           'id_switches': report.get('id_switches'), 'frames_scored': frames,
           'switches_per_100': 100.0 * (report.get('id_switches') or 0) / max(frames, 1),
           'pose_deg': pose, 'pose_deg_per_object': per_object,
           'pose_deg_all_objects': pose_report.get('median'), 'latency_ms': report.get('latency_ms'),
           'cpu_probe_ms': probe}
    row['pass'] = (row['misclassification'] is not None
                   and row['misclassification'] <= TARGETS['misclassification']
                   and row['switches_per_100'] <= TARGETS['switches_per_100']
                   and (camera not in AFFINE_CAMERAS or (pose is not None and pose <= TARGETS['pose_deg'])))
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[7, 11])
    ap.add_argument('--kinds', nargs='+', default=['images', 'features'], choices=['images', 'features'])
    ap.add_argument('--scenes', nargs='+', default=None)
    ap.add_argument('--rate', type=float, default=1.0)
    ap.add_argument('--executor', choices=('events', 'single'), help="ms-replay's executor (default: its own)")
    ap.add_argument('--out', default=str(pathlib.Path(__file__).with_name('acceptance.json')))
    args = ap.parse_args(argv)
    rows = []
    domain = 100 + os.getpid() % 100
    with tempfile.TemporaryDirectory() as tmp:
        for scene, camera in scenes():
            if args.scenes and scene not in args.scenes:
                continue
            for kind in args.kinds:
                for seed in args.seeds:
                    row = run_one(scene, camera, seed, kind, args.rate, pathlib.Path(tmp), domain, args.executor)
                    rows.append(row)
                    if 'error' in row:
                        print(f'{scene:20s} {kind:8s} seed {seed:3d}  ERROR {row["error"]}', flush=True)
                        continue
                    pose = ('n/a' if row['pose_deg'] is None else
                            '/'.join(f'{p:.1f}' for p in row['pose_deg_per_object']))
                    p50 = (row['latency_ms'] or {}).get('p50')
                    print(f'{scene:20s} {kind:8s} seed {seed:3d}  mis {100 * row["misclassification"]:6.2f} %'
                          f'  switches/100 {row["switches_per_100"]:5.2f}  pose per object {pose:>16s} deg'
                          f'  {"pass" if row["pass"] else "FAIL"}  frames {row["frames_scored"]:3d}'
                          f'  latency p50 {p50 if p50 is None else round(p50):>5} ms'
                          f'  probe {row["cpu_probe_ms"]:4.0f} ms', flush=True)
    passed = sum(1 for r in rows if r.get('pass'))
    print(f'{passed}/{len(rows)} pass')
    pathlib.Path(args.out).write_text(json.dumps({'targets': TARGETS, 'rate': args.rate, 'rows': rows}, indent=1))


if __name__ == '__main__':
    main()
