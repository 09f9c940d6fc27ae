"""ms-bench: the speed of every part, measured in one run, as medians and ratios.

Writes bench/results.json (or --out) and prints a short table. Sections whose
inputs are absent (the Hopkins folder, the baselines under bench/, a bundled
bag) are skipped with a note, never faked.
"""
import argparse
import glob
import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

from ms_ros.core import registry
from ms_ros.core.metrics import misclassification
from ms_ros.core.trajectories import measurement_matrix
from ms_ros.synth.rigid_trajectories import random_rigid_trajectories

DEFAULT_HOPKINS = pathlib.Path(__file__).resolve().parents[3] / 'shared' / 'data' / 'hopkins155-dev'


def median_seconds(fn, repeats, budget_s=20.0):
    """Median wall time of fn() over repeats runs (fewer when one run is slow)."""
    times = []
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget_s and len(times) >= 1:
            break
    return float(np.median(times)), len(times)


def _log(*args):
    print(*args, file=sys.stderr, flush=True)


def bench_scaling(methods, repeats, quick):
    """Segmentation time per window against N (F=30) and against F (N=300)."""
    Ns = [100, 300, 1000] if quick else [100, 300, 600, 1000, 2000]
    Fs = [5, 30] if quick else [5, 10, 30, 60, 100]
    out = {}
    for method in methods:
        rows = {'vs_N': {}, 'vs_F': {}}
        slow = False
        for N in Ns:
            if slow:
                break
            X, truth = random_rigid_trajectories((N // 2, N - N // 2), F=30, seed=N)
            seg = registry.make_segmenter(method, n_objects=2)
            t, reps = median_seconds(lambda: seg.fit(X), repeats)
            err = misclassification(seg.labels_, truth)
            rows['vs_N'][N] = {'seconds': t, 'repeats': reps, 'error': err}
            _log(f'  {method:22s} N={N:5d} F=30   {t * 1e3:9.2f} ms  err {err * 100:5.2f} %')
            slow = t > 5.0
        for F in Fs:
            X, truth = random_rigid_trajectories((150, 150), F=F, seed=F)
            seg = registry.make_segmenter(method, n_objects=2)
            t, reps = median_seconds(lambda: seg.fit(X), repeats)
            rows['vs_F'][F] = {'seconds': t, 'repeats': reps,
                               'error': misclassification(seg.labels_, truth)}
            _log(f'  {method:22s} N=  300 F={F:<4d} {t * 1e3:9.2f} ms')
        out[method] = rows
    return out


def growth_exponent(points):
    """Least-squares slope of log time against log size: time ~ size^slope."""
    sizes = np.array([float(k) for k in points])
    times = np.array([v['seconds'] for v in points.values()])
    if len(sizes) < 2:
        return None
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


def load_hopkins(directory):
    import scipy.io
    for path in sorted(glob.glob(os.path.join(directory, '*_truth.mat'))):
        m = scipy.io.loadmat(path)
        x = m['x'] if 'x' in m else m['y']
        X = np.transpose(x[:2] / x[2:3], (2, 1, 0))   # (F, N, 2)
        yield os.path.basename(path), X, m['s'].ravel()


def bench_hopkins(directory, repeats, with_baselines):
    """Default segmenter against the baselines on the same sequences, same process."""
    contenders = {'sim': lambda X, n: registry.make_segmenter('sim', n_objects=n).fit(X).labels_}
    if with_baselines:
        try:
            sys.path.insert(0, str(pathlib.Path.cwd()))
            from bench.ssc_admm import ssc_segment
            contenders['ssc-admm'] = lambda X, n: ssc_segment(measurement_matrix(X), n)
        except ImportError as err:
            _log(f'  (no SSC baseline: {err})')
        try:
            from sklearn.cluster import SpectralClustering

            def sklearn_spectral(X, n):
                feats = measurement_matrix(X).T
                return SpectralClustering(n_clusters=n, affinity='nearest_neighbors',
                                          random_state=0).fit_predict(feats)
            contenders['sklearn-spectral'] = sklearn_spectral
        except ImportError as err:
            _log(f'  (no scikit-learn baseline: {err})')
    results = {name: {'errors': [], 'seconds': []} for name in contenders}
    for fname, X, s in load_hopkins(directory):
        n = len(np.unique(s))
        for name, fn in contenders.items():
            reps = repeats if name == 'sim' else 1
            times = []
            for _ in range(reps):
                t0 = time.perf_counter()
                labels = fn(X, n)
                times.append(time.perf_counter() - t0)
            results[name]['errors'].append(misclassification(labels, s))
            results[name]['seconds'].append(float(np.median(times)))
    summary = {}
    for name, r in results.items():
        summary[name] = {'mean_error': float(np.mean(r['errors'])),
                         'median_seconds': float(np.median(r['seconds'])),
                         'sequences': len(r['errors'])}
    if 'ssc-admm' in summary:
        summary['speedup_sim_vs_ssc'] = summary['ssc-admm']['median_seconds'] / summary['sim']['median_seconds']
    return summary


def bench_tracker(repeats):
    """Frames per second of the KLT tracker on 640x480 images with 300 and 1,000 features."""
    import cv2
    from ms_ros.tracking.klt import KLTTracker
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((960, 1280)) * 255).astype(np.uint8), (0, 0), 2.0)
    frames = [np.ascontiguousarray(base[100 + 2 * i:580 + 2 * i, 100 + 3 * i:740 + 3 * i])
              for i in range(60)]
    out = {}
    for n in (300, 1000):
        tracker = KLTTracker(max_features=n)
        tracker.step(frames[0])
        t0 = time.perf_counter()
        counts = []
        for f in frames[1:]:
            counts.append(len(tracker.step(f)))
        dt = time.perf_counter() - t0
        out[n] = {'fps': (len(frames) - 1) / dt, 'mean_features': float(np.mean(counts))}
    return out


def bench_replay(bag):
    """End-to-end latency at real time, and throughput at --rate 0, from ms-replay --json."""
    out = {}
    exe = pathlib.Path(sys.executable).with_name('ms-replay')
    for rate in ('1', '0'):
        t0 = time.perf_counter()
        proc = subprocess.run([str(exe), str(bag), '--rate', rate, '--json',
                               '--out', f'out/bench_replay_rate{rate}'],
                              capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            out[f'rate{rate}'] = {'error': proc.stderr.strip().splitlines()[-1:]}
            continue
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        out[f'rate{rate}'] = {'latency_ms': summary.get('latency_ms'), 'frames': summary.get('frames'),
                              'wall_seconds': wall, 'fps_including_startup': summary.get('frames', 0) / wall,
                              'misclassification': summary.get('misclassification')}
    return out


def plot_scaling(scaling, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method, rows in scaling.items():
        Ns = sorted(int(k) for k in rows['vs_N'])
        ax.loglog(Ns, [rows['vs_N'][n]['seconds'] * 1e3 for n in Ns], 'o-', label=method)
    ax.axhline(33.3, color='grey', ls='--', lw=0.8)
    ax.text(110, 36, '30 Hz frame budget', color='grey', fontsize=8)
    ax.set_xlabel('trajectories N (F = 30 frames)')
    ax.set_ylabel('segmentation time per window [ms]')
    ax.legend(fontsize=8)
    ax.grid(True, which='both', alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(prog='ms-bench', description=__doc__.splitlines()[0])
    p.add_argument('--out', default='bench/results.json')
    p.add_argument('--hopkins', default=str(DEFAULT_HOPKINS))
    p.add_argument('--methods', default=','.join(registry.METHODS))
    p.add_argument('--repeats', type=int, default=7)
    p.add_argument('--quick', action='store_true', help='fewer sizes, for a smoke run')
    p.add_argument('--bag', default=None, help='bag for the end-to-end section (default: bundled demo bag)')
    p.add_argument('--skip', default='', help='comma list of sections to skip: scaling,hopkins,tracker,replay')
    args = p.parse_args(argv)
    skip = set(filter(None, args.skip.split(',')))
    results = {'machine': {'cpus': os.cpu_count()}, 'time': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}

    methods = []
    for m in args.methods.split(','):
        try:
            registry.segmenter_class(m)
            methods.append(m)
        except (ImportError, AttributeError, ValueError) as err:
            _log(f'skip method {m}: {err}')
    if 'scaling' not in skip:
        _log('segmentation time per window')
        results['scaling'] = bench_scaling(methods, args.repeats, args.quick)
        results['growth'] = {m: {'N_exponent': growth_exponent(r['vs_N']),
                                 'F_exponent': growth_exponent(r['vs_F'])}
                             for m, r in results['scaling'].items()}
        png = pathlib.Path(args.out).with_name('time_vs_N.png')
        png.parent.mkdir(parents=True, exist_ok=True)
        plot_scaling(results['scaling'], png)
        results['plot'] = str(png)
    if 'hopkins' not in skip:
        if os.path.isdir(args.hopkins):
            _log('Hopkins155 dev: sim against baselines')
            results['hopkins'] = bench_hopkins(args.hopkins, args.repeats, with_baselines=True)
        else:
            _log(f'skip hopkins: {args.hopkins} not found')
    if 'tracker' not in skip:
        try:
            results['tracker'] = bench_tracker(args.repeats)
        except ImportError as err:
            _log(f'skip tracker: {err}')
    if 'replay' not in skip:
        bag = args.bag or _default_bag()
        if bag:
            _log(f'end-to-end replay of {bag}')
            results['replay'] = bench_replay(bag)
        else:
            _log('skip replay: no bundled bag')

    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, 'w') as fh:
        json.dump(results, fh, indent=2, default=str)
    print_table(results)
    print(f'\nwrote {args.out}')
    return 0


def _default_bag():
    here = pathlib.Path.cwd() / 'bags'
    for name in ('demo_two_bodies', 'two_bodies'):
        if (here / name).is_dir():
            return here / name
    found = sorted(p for p in here.glob('*') if p.is_dir()) if here.is_dir() else []
    return found[0] if found else None


def print_table(r):
    if 'scaling' in r:
        print('\nsegmentation time per window, median [ms]')
        for m, rows in r['scaling'].items():
            cells = '  '.join(f'N={n}:{v["seconds"] * 1e3:.1f}' for n, v in rows['vs_N'].items())
            g = r['growth'][m]
            print(f'  {m:22s} {cells}   ~N^{g["N_exponent"]:.2f} ~F^{g["F_exponent"]:.2f}')
    if 'hopkins' in r:
        print('\nHopkins155 dev, n given')
        for name, v in r['hopkins'].items():
            if isinstance(v, dict):
                print(f'  {name:18s} mean error {v["mean_error"] * 100:5.2f} %   '
                      f'median {v["median_seconds"] * 1e3:8.1f} ms/sequence')
        if 'speedup_sim_vs_ssc' in r['hopkins']:
            print(f'  sim is {r["hopkins"]["speedup_sim_vs_ssc"]:.0f}x faster than SSC-ADMM')
    if 'tracker' in r:
        for n, v in r['tracker'].items():
            print(f'\ntracker 640x480, {n} features: {v["fps"]:.0f} frames/s')
    if 'replay' in r:
        for k, v in r['replay'].items():
            print(f'\nreplay {k}: {v}')


if __name__ == '__main__':
    sys.exit(main())
