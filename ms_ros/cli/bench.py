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


def median_seconds(fn, repeats, budget_s=5.0, warm_up=True):
    """Median wall time of fn() over repeats runs after one untimed run (fewer when slow).

    The machine is shared: the median CPU time of the same runs is kept too
    (median_seconds.last_cpu), as the cost without other processes' interference.
    """
    if warm_up:
        t0 = time.perf_counter()
        fn()
        # A slow method: its warm-up run is the measurement's first sample.
        first = time.perf_counter() - t0
        if first > budget_s:
            median_seconds.last_cpu = None
            return first, 1
    times, cpu = [], []
    start = time.perf_counter()
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if time.perf_counter() - start > budget_s and len(times) >= 1:
            break
    median_seconds.last_cpu = float(np.median(cpu))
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
            rows['vs_N'][N] = {'seconds': t, 'cpu_seconds': median_seconds.last_cpu, 'repeats': reps,
                               'error': err}
            _log(f'  {method:22s} N={N:5d} F=30   {t * 1e3:9.2f} ms  err {err * 100:5.2f} %')
            slow = t > 5.0
        for F in Fs:
            X, truth = random_rigid_trajectories((150, 150), F=F, seed=F)
            seg = registry.make_segmenter(method, n_objects=2)
            t, reps = median_seconds(lambda: seg.fit(X), repeats)
            rows['vs_F'][F] = {'seconds': t, 'cpu_seconds': median_seconds.last_cpu, 'repeats': reps,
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
                import warnings
                feats = measurement_matrix(X).T
                with warnings.catch_warnings():
                    # A disconnected kNN graph is this baseline's known weakness, not news.
                    warnings.simplefilter('ignore', UserWarning)
                    return SpectralClustering(n_clusters=n, affinity='nearest_neighbors',
                                              random_state=0).fit_predict(feats)
            contenders['sklearn-spectral'] = sklearn_spectral
        except ImportError as err:
            _log(f'  (no scikit-learn baseline: {err})')
    results = {name: {'errors': [], 'seconds': [], 'cpu': []} for name in contenders}
    fn0 = contenders['sim']
    for fname, X, s in load_hopkins(directory):
        n = len(np.unique(s))
        fn0(X, n)      # warm-up (imports, first-call costs) outside the timing
        for name, fn in contenders.items():
            reps = repeats if name == 'sim' else 1
            times, cpu = [], []
            for _ in range(reps):
                t0, c0 = time.perf_counter(), time.process_time()
                labels = fn(X, n)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            results[name]['errors'].append(misclassification(labels, s))
            results[name]['seconds'].append(float(np.median(times)))
            results[name]['cpu'].append(float(np.median(cpu)))
    summary = {}
    for name, r in results.items():
        summary[name] = {'mean_error': float(np.mean(r['errors'])),
                         'median_seconds': float(np.median(r['seconds'])),
                         'median_cpu_seconds': float(np.median(r['cpu'])),
                         'sequences': len(r['errors'])}
    for name in list(summary):
        if name != 'sim':
            # Ratios on the same sequences: time per sequence against sim, errors side by side.
            summary[f'speedup_sim_vs_{name}'] = (summary[name]['median_seconds']
                                                 / summary['sim']['median_seconds'])
            summary[f'sim_more_accurate_than_{name}'] = bool(
                summary['sim']['mean_error'] < summary[name]['mean_error'])
    if 'ssc-admm' in summary:
        summary['speedup_sim_vs_ssc'] = summary['speedup_sim_vs_ssc-admm']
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
    # One OpenCV thread, as tracker_node runs it (its opencv_threads parameter).
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for n in (300, 1000):
            out[n] = _tracker_fps(KLTTracker(max_features=n), frames)
    finally:
        cv2.setNumThreads(threads)
    return out


def _tracker_fps(tracker, frames):
    """{'fps', 'mean_features'} of tracker over frames (the first one starts the tracks)."""
    tracker.step(frames[0])
    t0 = time.perf_counter()
    counts = [len(tracker.step(f)) for f in frames[1:]]
    dt = time.perf_counter() - t0
    return {'fps': (len(frames) - 1) / dt, 'mean_features': float(np.mean(counts))}


def bench_online(repeats, n_features=300, frames=120):
    """OnlineSegmenter.process() latency per frame (p50/p99) on a 30 Hz stream of rigid bodies.

    Each background mode of the node: 'process' (the default: the batch fit in a child
    process), 'off' (the fit in line, every run_every frames).
    """
    from ms_ros.core.online import OnlineSegmenter
    X, _ = random_rigid_trajectories((n_features // 2, n_features - n_features // 2), F=frames, seed=7)
    ids = np.arange(n_features)
    out = {}
    for mode, poses in (('process', True), ('process', False), ('off', True)):
        seg = OnlineSegmenter(method='sim', background=mode, compute_poses=poses)
        seg.warm_up()
        times, fits = [], []
        try:
            for f in range(frames):
                t0 = time.perf_counter()
                res = seg.process(ids, X[f, :, 0], X[f, :, 1], stamp=int(f * 1e9 / 30))
                times.append(time.perf_counter() - t0)
                if res is not None and res.stats.get('ran_segmenter'):
                    fits.append(res.stats['segment_seconds'])
                if mode == 'process':
                    # Real time: the rest of the 33 ms frame period is the child's to fit in.
                    time.sleep(max(0.0, 1 / 30 - times[-1]))
        finally:
            seg.close()
        t = np.array(times[seg.min_frames:]) * 1e3
        mode_name = mode if poses else f'{mode}, no poses'
        out[mode_name] = {'frame_ms_p50': float(np.percentile(t, 50)), 'frame_ms_p99': float(np.percentile(t, 99)),
                     'fit_ms_median': float(np.median(fits) * 1e3) if fits else None,
                     'fits': len(fits), 'frames': len(t), 'features': n_features}
        _log(f'  online {mode_name:18s} p50 {out[mode_name]["frame_ms_p50"]:.1f} ms  '
             f'p99 {out[mode_name]["frame_ms_p99"]:.1f} ms  fits {len(fits)}')
    return out


def _replay_once(exe, bag, rate, out_dir):
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe), str(bag), '--rate', rate, '--json', '--out', out_dir],
                          capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {'error': proc.stderr.strip().splitlines()[-1:]}
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    frames = summary.get('frames') or 0
    return {'latency_ms': summary.get('latency_ms'), 'frames': frames,
            # 'seconds': nodes up, discovery, the bag played and drained (ms-replay's own clock);
            # wall: the whole command, Python start-up, imports and scoring included.
            'seconds': summary.get('seconds'), 'fps': summary.get('fps'),
            'wall_seconds': wall, 'fps_including_startup': frames / wall,
            'misclassification': summary.get('misclassification')}


def _replay_median(exe, bag, rate, out_dir, repeats):
    """_replay_once `repeats` times; the medians of p99 latency and whole-command fps, and every run."""
    runs = [_replay_once(exe, bag, rate, out_dir) for _ in range(repeats)]
    good = [r for r in runs if 'error' not in r]
    if not good:
        return runs[0]
    # The run of median whole-command time stands for the bag; the medians are the targets.
    res = dict(sorted(good, key=lambda r: r['wall_seconds'])[len(good) // 2])
    p99 = [r['latency_ms']['p99'] for r in good if (r.get('latency_ms') or {}).get('p99') is not None]
    res['p99_median_ms'] = float(np.median(p99)) if p99 else None
    res['fps_including_startup_median'] = float(np.median([r['fps_including_startup'] for r in good]))
    res['runs'] = [{k: r.get(k) for k in ('wall_seconds', 'fps', 'fps_including_startup', 'latency_ms')}
                   for r in good]
    return res


def bench_replay(bag, all_bags=(), repeats=3):
    """End-to-end latency at real time, and throughput at --rate 0 on every bag, from ms-replay --json.

    Each replay is repeated `repeats` times and the medians are reported (the machine is noisy).
    """
    out = {}
    exe = pathlib.Path(sys.executable).with_name('ms-replay')
    pathlib.Path('out').mkdir(exist_ok=True)
    out['rate1'] = _replay_median(exe, bag, '1', 'out/bench_replay_rate1', repeats)
    out['rate1']['bag'] = pathlib.Path(bag).name
    _log(f'  rate 1 {pathlib.Path(bag).name}: p99 median {out["rate1"].get("p99_median_ms")} ms')
    for b in (all_bags or [bag]):
        name = pathlib.Path(b).name
        out[f'rate0 {name}'] = _replay_median(exe, b, '0', f'out/bench_replay_rate0_{name}', repeats)
        r = out[f'rate0 {name}']
        _log(f'  rate 0 {name}: {r.get("fps")} fps, {r.get("fps_including_startup_median")} fps whole command')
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
    p.add_argument('--skip', default='', help='comma list of sections to skip: '
                   'scaling,hopkins,tracker,online,replay')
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
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def section(name, fn):
        """Run one section; a failure is recorded, never fatal; the JSON is rewritten after each."""
        if name in skip:
            return
        try:
            value = fn()
        except Exception as err:      # one broken section must not lose the others' numbers
            import traceback
            traceback.print_exc()
            value = {'error': f'{type(err).__name__}: {err}'}
        if value is not None:
            results[name] = value
        with open(out, 'w') as fh:
            json.dump(results, fh, indent=2, default=str)

    def scaling():
        _log('segmentation time per window')
        rows = bench_scaling(methods, args.repeats, args.quick)
        results['growth'] = {m: {'N_exponent': growth_exponent(r['vs_N']),
                                 'F_exponent': growth_exponent(r['vs_F'])} for m, r in rows.items()}
        png = out.with_name('time_vs_N.png')
        plot_scaling(rows, png)
        results['plot'] = str(png)
        return rows

    def hopkins():
        if not os.path.isdir(args.hopkins):
            _log(f'skip hopkins: {args.hopkins} not found')
            return None
        _log('Hopkins155 dev: sim against baselines')
        return bench_hopkins(args.hopkins, args.repeats, with_baselines=True)

    def online():
        _log('OnlineSegmenter per-frame latency')
        return bench_online(args.repeats)

    def replay():
        bag = args.bag or _default_bag()
        if not bag:
            _log('skip replay: no bundled bag')
            return None
        _log(f'end-to-end replay of {bag}')
        return bench_replay(bag, [] if args.bag else _all_bags())

    section('scaling', scaling)
    section('hopkins', hopkins)
    section('tracker', lambda: bench_tracker(args.repeats))
    section('online', online)
    section('replay', replay)
    results['targets'] = targets(results)
    with open(out, 'w') as fh:
        json.dump(results, fh, indent=2, default=str)
    print_table(results)
    print(f'\nwrote {args.out}')
    return 0


def targets(r):
    """The issue's targets, each as {'value', 'limit', 'pass'} (missing sections: absent)."""
    t = {}

    def put(name, value, limit, at_most=True):
        if value is not None:
            t[name] = {'value': value, 'limit': limit,
                       'pass': bool(value <= limit if at_most else value >= limit)}
    h = r.get('hopkins', {})
    if 'sim' in h:
        put('sim ms per Hopkins sequence (median)', h['sim']['median_seconds'] * 1e3, 10.0)
    if 'ssc-admm' in h:
        put('sim speed-up over SSC-ADMM', h['speedup_sim_vs_ssc-admm'], 10.0, at_most=False)
        put('sim error minus SSC-ADMM error [%]',
            100 * (h['sim']['mean_error'] - h['ssc-admm']['mean_error']), 0.0)
    sim = r.get('scaling', {}).get('sim', {}).get('vs_N', {})
    if 2000 in sim:
        put('sim ms at N=2000, F=30', sim[2000]['seconds'] * 1e3, 100.0)
    if 300 in sim:
        put('sim ms at N=300, F=30 (synthetic, n given)', sim[300]['seconds'] * 1e3, 10.0)
    trk = r.get('tracker', {})
    if 300 in trk:
        put('tracker frames/s, 640x480, 300 features', trk[300]['fps'], 60.0, at_most=False)
    rep = r.get('replay', {})
    rate1 = rep.get('rate1') or {}
    p99 = rate1.get('p99_median_ms', (rate1.get('latency_ms') or {}).get('p99'))
    put('replay --rate 1 p99 latency image -> labels [ms] (median of runs)', p99, 33.0)
    for k, v in rep.items():
        if k.startswith('rate0') and 'fps_including_startup' in v:
            fps = v.get('fps_including_startup_median', v['fps_including_startup'])
            put(f'replay --rate 0 frames/s, whole command ({k[6:]}, median of runs)', fps, 30.0, at_most=False)
    return t


def _all_bags():
    here = pathlib.Path.cwd() / 'bags'
    return sorted(p for p in here.glob('*') if (p / 'metadata.yaml').is_file()) if here.is_dir() else []


def _default_bag():
    here = pathlib.Path.cwd() / 'bags'
    for name in ('demo_two_bodies', 'two_bodies'):
        if (here / name).is_dir():
            return here / name
    found = sorted(p for p in here.glob('*') if p.is_dir()) if here.is_dir() else []
    return found[0] if found else None


def print_table(r):
    if 'scaling' in r:
        print('\nsegmentation time per window, median wall [ms] (F = 30; F varied at N = 300)')
        for m, rows in r['scaling'].items():
            cells = '  '.join(f'N={n}:{v["seconds"] * 1e3:.1f}' for n, v in rows['vs_N'].items())
            fcells = '  '.join(f'F={f}:{v["seconds"] * 1e3:.1f}' for f, v in rows['vs_F'].items())
            g = r['growth'][m]
            print(f'  {m:22s} {cells}   ~N^{g["N_exponent"]:.2f}\n  {"":22s} {fcells}   ~F^{g["F_exponent"]:.2f}')
    if 'hopkins' in r:
        print('\nHopkins155 dev, n given')
        for name, v in r['hopkins'].items():
            if isinstance(v, dict):
                print(f'  {name:18s} mean error {v["mean_error"] * 100:5.2f} %   '
                      f'median {v["median_seconds"] * 1e3:8.1f} ms/sequence (cpu {v["median_cpu_seconds"] * 1e3:.1f})')
        for name, v in r['hopkins'].items():
            if name.startswith('speedup_sim_vs_') and name != 'speedup_sim_vs_ssc':
                other = name[len('speedup_sim_vs_'):]
                better = r['hopkins'].get(f'sim_more_accurate_than_{other}')
                print(f'  sim vs {other}: {v:.1f}x faster, {"more" if better else "NOT more"} accurate')
    if 'tracker' in r:
        print()
        for n, v in r['tracker'].items():
            print(f'tracker 640x480, {n} features: {v["fps"]:.0f} frames/s')
    if 'online' in r:
        print('\nOnlineSegmenter.process per frame, 300 features')
        for mode, v in r['online'].items():
            fit = '-' if v['fit_ms_median'] is None else f'{v["fit_ms_median"]:.1f}'
            print(f'  background={mode:18s} p50 {v["frame_ms_p50"]:.1f} ms  p99 {v["frame_ms_p99"]:.1f} ms  '
                  f'fit median {fit} ms over {v["fits"]} fits')
    if r.get('targets'):
        print('\ntargets (issue 7)')
        for name, v in r['targets'].items():
            print(f'  {"PASS" if v["pass"] else "FAIL"}  {name}: {v["value"]:.1f} (limit {v["limit"]:g})')
    if 'replay' in r:
        print('\nms-replay')
        for k, v in r['replay'].items():
            if 'error' in v:
                print(f'  {k}: failed: {v["error"]}')
                continue
            lat = v['latency_ms'] or {}
            p50 = '-' if lat.get('p50') is None else f'{lat["p50"]:.1f}'
            p99 = '-' if lat.get('p99') is None else f'{lat["p99"]:.1f}'
            runs = ', '.join(f'{x["fps_including_startup"]:.1f}' for x in v.get('runs', []))
            print(f'  {k:32s} {v["frames"]} frames  {v["fps"]:.1f} frames/s (whole command '
                  f'{v.get("fps_including_startup_median", v["fps_including_startup"]):.1f}, runs {runs})'
                  f'  latency p50 {p50} ms p99 {p99} ms (median p99 of runs {v.get("p99_median_ms") or float("nan"):.1f})')


if __name__ == '__main__':
    sys.exit(main())
