"""Per-frame pose cost of OnlineSegmenter (its _poses step) now and at a baseline git revision.

Usage: .venv/bin/python bench/bench_poses.py [--baseline 95b4b49] [--frames 150] [--features 300]
Streams rigid bodies at 30 Hz (background='process', as the node runs it, one BLAS thread)
and prints p50 / p99 / max of the _poses time (wall clock and this thread's CPU time, which
other load on the host does not inflate) and of the whole process() call, with and without
poses; the same in a child process on `git archive BASELINE ms_ros` for before/after.
Also the median relative-rotation error (degrees) of the published rotations over 30 frames
against the truth, per (object id, true body), under the better depth mirror.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _stream(n_bodies, n_features, frames, seed=7):
    """(F, N, 2) pixels, labels and true rotations (F, K, 3, 3) of smoothly turning bodies."""
    import numpy as np
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(seed)
    per = [n_features // n_bodies] * n_bodies
    per[-1] += n_features - sum(per)
    t = np.arange(frames)[:, None]
    blocks, labels, truth = [], [], []
    for k, P in enumerate(per):
        S = rng.uniform(-60, 60, (3, P))
        w, a = rng.normal(scale=0.01, size=3), rng.normal(scale=0.25, size=3)
        R0 = Rotation.random(random_state=k).as_matrix()
        R = Rotation.from_rotvec(w * t + a * np.sin(t / 15.0)).as_matrix() @ R0
        wobble = np.column_stack([np.sin(t[:, 0] / 20.0), np.cos(t[:, 0] / 25.0)]) * 30
        centre = rng.uniform([160, 120], [480, 360]) + wobble
        blocks.append(np.einsum('fij,jp->fpi', R[:, :2], S) + centre[:, None, :])
        labels.append(np.full(P, k))
        truth.append(R)
    X = np.concatenate(blocks, axis=1) + rng.normal(scale=0.1, size=(frames, n_features, 2))
    return X, np.concatenate(labels), np.stack(truth, axis=1)


def _percentiles(ms):
    import numpy as np
    return {'p50': float(np.percentile(ms, 50)), 'p99': float(np.percentile(ms, 99)), 'max': float(np.max(ms))}


def _angle(R):
    import numpy as np
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def worker(frames, n_features, n_bodies):
    """One measurement in this interpreter (whichever ms_ros it imports); JSON on stdout."""
    import numpy as np
    import threadpoolctl
    threadpoolctl.threadpool_limits(1)
    import ms_ros
    from ms_ros.core.online import OnlineSegmenter
    X, labels, truth = _stream(n_bodies, n_features, frames)
    ids = np.arange(n_features)
    sigma = np.full(n_features, 0.1)
    out = {'ms_ros': str(pathlib.Path(ms_ros.__file__).parent)}
    for poses in (True, False):
        seg = OnlineSegmenter(method='sim', background='process', compute_poses=poses)
        seg.warm_up()
        pose_t, pose_cpu, frame_t, published = [], [], [], {}
        orig = seg._poses

        def timed(*a):
            t0, c0 = time.perf_counter(), time.thread_time()
            r = orig(*a)
            pose_t.append(time.perf_counter() - t0)
            pose_cpu.append(time.thread_time() - c0)
            return r
        seg._poses = timed
        try:
            for f in range(frames):
                t0 = time.perf_counter()
                res = seg.process(ids, X[f, :, 0], X[f, :, 1], sigma=sigma, stamp=int(f * 1e9 / 30))
                frame_t.append(time.perf_counter() - t0)
                if res is not None and poses:
                    for k, obj in enumerate(res.object_ids):
                        members = labels[np.isin(ids, res.ids[res.labels == obj])]
                        true = np.bincount(members, minlength=n_bodies).argmax()
                        published.setdefault((int(obj), int(true)), {})[f] = res.rotations[k]
                time.sleep(max(0.0, 1 / 30 - frame_t[-1]))
        finally:
            seg.close()
        skip = 2 * seg.min_frames
        p, fr = np.array(pose_t[skip:]) * 1e3, np.array(frame_t[skip:]) * 1e3
        pc = np.array(pose_cpu[skip:]) * 1e3
        name = 'poses' if poses else 'no poses'
        out[name] = {'poses_ms': _percentiles(p), 'poses_cpu_ms': _percentiles(pc), 'frame_ms': _percentiles(fr)}
        if poses:
            errors = {}
            D = np.diag([1.0, 1.0, -1.0])
            for (obj, true), chain in published.items():
                fs = sorted(chain)
                e = {False: [], True: []}
                for f in fs:
                    if f - 30 in chain:
                        rel_true = truth[f, true] @ truth[f - 30, true].T
                        rel = chain[f] @ chain[f - 30].T
                        e[False].append(_angle(rel.T @ rel_true))
                        e[True].append(_angle((D @ rel @ D).T @ rel_true))
                if e[False]:
                    errors[f'{obj}->{true}'] = float(min(np.median(e[False]), np.median(e[True])))
            out[name]['pose_error_deg_median'] = errors
    print(json.dumps(out))


def _run(pythonpath, args):
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
    if pythonpath:
        env['PYTHONPATH'] = pythonpath + os.pathsep + env.get('PYTHONPATH', '')
    cmd = [sys.executable, str(pathlib.Path(__file__).resolve()), '--worker', '--frames', str(args.frames),
           '--features', str(args.features), '--bodies', str(args.bodies)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, cwd=tempfile.gettempdir())
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _print(label, result):
    print(f'{label}  ({result["ms_ros"]})')
    for name in ('poses', 'no poses'):
        r = result[name]
        cells = [f'{label} p50 {r[key]["p50"]:6.2f}  p99 {r[key]["p99"]:6.2f}  max {r[key]["max"]:6.2f} ms'
                 for label, key in (('_poses wall', 'poses_ms'), ('_poses CPU', 'poses_cpu_ms'),
                                    ('process() wall', 'frame_ms'))]
        print(f'  {name:9s} ' + ' | '.join(cells))
    errs = result['poses'].get('pose_error_deg_median', {})
    print('  30-frame relative rotation error, median deg (object->true body): '
          + ', '.join(f'{k} {v:.2f}' for k, v in sorted(errs.items())))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--baseline', default='95b4b49', help="git revision for 'before' (default: the last one before the incremental poses; '' to skip)")
    parser.add_argument('--frames', type=int, default=150)
    parser.add_argument('--features', type=int, default=300)
    parser.add_argument('--bodies', type=int, default=3)
    parser.add_argument('--worker', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args.frames, args.features, args.bodies)
    print(f'{args.bodies} bodies, {args.features} features, {args.frames} frames at 30 Hz')
    if args.baseline:
        with tempfile.TemporaryDirectory() as tmp:
            archive = subprocess.run(['git', '-C', str(ROOT), 'archive', args.baseline, 'ms_ros'],
                                     capture_output=True, check=True).stdout
            subprocess.run(['tar', '-x', '-C', tmp], input=archive, check=True)
            _print(f'before ({args.baseline})', _run(tmp, args))
    _print('after (work tree)', _run(str(ROOT), args))


if __name__ == '__main__':
    main()
