"""Many-trial accuracy and run time of the PDA segmenters (Vidal & Ma 2006) on synthetic two-view scenes.

Usage: .venv/bin/python bench/bench_pda.py [--trials T] [--out bench/pda.json]
       .venv/bin/python bench/bench_pda.py --hopkins DIR [--methods pda-affine,...]
Prints a table and writes JSON: misclassification for 2 and 3 motions at 0.5 px,
the section 5.2 experiment (3-D translations, 2 objects, noise 0..1 px, PDA and
PDA + EM), and seconds per fit on 300 correspondences. With --hopkins, instead
the Hopkins155-style table (n from truth, all frames combined as in note 9).
"""
import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'test'))

from ms_ros.core.metrics import best_label_mapping, misclassification  # noqa: E402
from ms_ros.core.pda_segmenters import (PDAAffine2D, PDAFundamental, PDAHomography,  # noqa: E402
                                        PDASimilarity2D, PDATranslational2D, PDATranslational3D)
from test_pda_scenes import (K_CAM, frames, scene_2d, scene_planes, scene_rigid,  # noqa: E402
                             scene_translational_3d)

METHODS = {
    'pda-translational': (PDATranslational2D, lambda n, N, s, r: scene_2d('translational', n, N, s, r)),
    'pda-similarity': (PDASimilarity2D, lambda n, N, s, r: scene_2d('similarity', n, N, s, r)),
    'pda-affine': (PDAAffine2D, lambda n, N, s, r: scene_2d('affine', n, N, s, r)),
    'pda-3d-translational': (PDATranslational3D, scene_translational_3d),
    'pda-fundamental': (PDAFundamental, scene_rigid),
    'pda-homography': (PDAHomography, scene_planes),
}


def epipole_error_deg(est, labels, T):
    errs = []
    for k, i in best_label_mapping(est.labels_, labels).items():
        t = np.linalg.solve(K_CAM, est.models_[k]['epipole'])
        errs.append(np.degrees(np.arccos(min(abs(t @ T[i]) / np.linalg.norm(t), 1.0))))
    return float(np.mean(errs))


def hopkins(directory, methods):
    """Mean / median misclassification (%) for 2, 3 and all motions over every *_truth.mat."""
    import scipy.io as sio
    from ms_ros.core.registry import make_segmenter
    for method in methods:
        rows = []
        for f in sorted(pathlib.Path(directory).glob('*_truth.mat')):
            d = sio.loadmat(f)
            X = np.transpose(d['y'][:2], (2, 1, 0))
            truth = d['s'].ravel()
            t0 = time.perf_counter()
            est = make_segmenter(method, n_objects=len(np.unique(truth))).fit(X)
            rows.append((len(np.unique(truth)), misclassification(est.labels_, truth),
                         time.perf_counter() - t0))
        r = np.array(rows)
        out = {'method': method, 'seconds_per_sequence': round(float(r[:, 2].mean()), 3)}
        for name, m in (('2', r[:, 0] == 2), ('3', r[:, 0] == 3), ('all', r[:, 0] > 0)):
            out[name] = {'mean': round(100 * float(r[m, 1].mean()), 2),
                         'median': round(100 * float(np.median(r[m, 1])), 2), 'count': int(m.sum())}
        print(json.dumps(out), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--trials', type=int, default=100)
    ap.add_argument('--points', type=int, default=300)
    ap.add_argument('--out', default=str(ROOT / 'bench' / 'pda.json'))
    ap.add_argument('--hopkins', help='directory of *_truth.mat: run the Hopkins table instead')
    ap.add_argument('--methods', default=','.join(METHODS))
    args = ap.parse_args()
    if args.hopkins:
        hopkins(args.hopkins, args.methods.split(','))
        return
    rng = np.random.default_rng(2006)
    out = {'trials': args.trials, 'points': args.points, 'noise_px': 0.5, 'models': {}}
    print(f'{"method":22s} {"n":>2s} {"err PDA":>8s} {"err PDA+EM":>10s} {"n-est ok":>8s} {"s/fit":>7s}')
    for name, (cls, gen) in METHODS.items():
        res = {}
        for n in (2, 3):
            e0, e1, ok, secs = [], [], [], []
            for _ in range(args.trials):
                x1, x2, labels, _ = gen(n, args.points, 0.5, rng)
                X = frames(x1, x2)
                e0.append(misclassification(cls(n_objects=n, em_iterations=0).fit(X).labels_, labels))
                t0 = time.perf_counter()
                est = cls(n_objects=n).fit(X)
                secs.append(time.perf_counter() - t0)
                e1.append(misclassification(est.labels_, labels))
                ok.append(cls().fit(X).n_objects_ == n)
            res[str(n)] = {'error_pda': float(np.mean(e0)), 'error_pda_em': float(np.mean(e1)),
                           'error_pda_em_median': float(np.median(e1)),
                           'n_estimated_correctly': float(np.mean(ok)),
                           'seconds_per_fit': float(np.mean(secs))}
            print(f'{name:22s} {n:2d} {100 * np.mean(e0):7.2f}% {100 * np.mean(e1):9.2f}% '
                  f'{100 * np.mean(ok):7.0f}% {np.mean(secs):7.4f}', flush=True)
        out['models'][name] = res
    # Section 5.2: 3-D translations, two objects, noise 0..1 px.
    paper = {}
    print('\nsection 5.2, 3-D translational, 2 objects:  noise  correct(PDA)  correct(PDA+EM)  epipole err PDA / PDA+EM (deg)')
    for noise in (0.0, 0.25, 0.5, 0.75, 1.0):
        c0, c1, a0, a1 = [], [], [], []
        for _ in range(args.trials):
            x1, x2, labels, T = scene_translational_3d(2, args.points, noise, rng)
            X = frames(x1, x2)
            for em, c, a in ((0, c0, a0), (50, c1, a1)):
                est = PDATranslational3D(n_objects=2, em_iterations=em).fit(X)
                c.append(1 - misclassification(est.labels_, labels))
                a.append(epipole_error_deg(est, labels, T))
        paper[str(noise)] = {'correct_pda': float(np.mean(c0)), 'correct_pda_em': float(np.mean(c1)),
                             'epipole_deg_pda': float(np.mean(a0)), 'epipole_deg_pda_em': float(np.mean(a1))}
        print(f'{"":44s}{noise:5.2f}  {100 * np.mean(c0):10.2f}%  {100 * np.mean(c1):13.2f}%  '
              f'{np.mean(a0):8.3f} / {np.mean(a1):.3f}', flush=True)
    out['paper_3d_translational'] = paper
    out['paper_3d_translational_mean'] = {k: float(np.mean([v[k] for v in paper.values()]))
                                          for k in next(iter(paper.values()))}
    print('mean over noise levels:', json.dumps(out['paper_3d_translational_mean']))
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1))
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
