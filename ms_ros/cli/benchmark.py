"""ms-benchmark: the Hopkins155 table (Tron & Vidal 2007) over every *_truth.mat in DIR.

    ms-benchmark DIR [--method M] [--n-objects-from-truth] [--json]
                     [--missing FRACTION [--seed S]]

Mean and median misclassification for 2 motions, 3 motions and all, and seconds per
sequence (segmentation alone). --missing replaces that fraction of the observations by NaN
in contiguous runs (features that appear late or vanish early; ms_ros.core.missing.drop_runs),
reproducibly from --seed and the file's position in the sorted list.
"""
import argparse
import json
import os
import sys

import numpy as np

from ms_ros.cli.progress import Progress
from ms_ros.cli.segment import (EXIT_BAD_INPUT, MethodUnavailable, error_line, segment_one,
                                segmenter_factory)
from ms_ros.core import registry
from ms_ros.core.io import TrajectoryFileError, load_trajectories
from ms_ros.core.missing import drop_runs

PROG = 'ms-benchmark'
PATTERN_SUFFIX = '_truth.mat'


def summarize(rows):
    """{'2': stats, '3': stats, ..., 'all': stats, 'seconds': {...}} from per-file rows.

    stats = {'sequences', 'mean', 'median'} of the misclassification (a fraction).
    """
    groups = {}
    for row in rows:
        groups.setdefault(str(row['n_objects_truth']), []).append(row['error'])
    table = {}
    for key in sorted(groups, key=int):
        table[key] = _stats(groups[key])
    table['all'] = _stats([row['error'] for row in rows])
    seconds = [row['seconds'] for row in rows]
    table['seconds'] = {'mean': float(np.mean(seconds)) if seconds else None,
                        'median': float(np.median(seconds)) if seconds else None}
    return table


def _stats(errors):
    return {'sequences': len(errors),
            'mean': float(np.mean(errors)) if errors else None,
            'median': float(np.median(errors)) if errors else None}


def format_table(table, method, protocol):
    """The standard table as text."""
    lines = [f'method {method}, {protocol}',
             f"{'':12s}{'sequences':>10s}{'mean':>10s}{'median':>10s}"]
    for key, stats in table.items():
        if key == 'seconds':
            continue
        name = 'all' if key == 'all' else f'{key} motions'
        mean = '-' if stats['mean'] is None else f"{100 * stats['mean']:.2f} %"
        median = '-' if stats['median'] is None else f"{100 * stats['median']:.2f} %"
        lines.append(f"{name:12s}{stats['sequences']:>10d}{mean:>10s}{median:>10s}")
    sec = table['seconds']
    if sec['mean'] is not None:
        lines.append(f"seconds per sequence: mean {sec['mean']:.4f}, median {sec['median']:.4f}")
    return '\n'.join(lines)


def build_parser():
    """Command-line interface of DESIGN.md (plus the missing-data protocol)."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('dir', metavar='DIR', help='folder of Hopkins155 *_truth.mat files')
    parser.add_argument('--method', default=registry.DEFAULT_METHOD, choices=list(registry.METHODS),
                        help=f'segmentation method (default {registry.DEFAULT_METHOD})')
    parser.add_argument('--n-objects-from-truth', action='store_true',
                        help='give the method the true number of motions (the benchmark protocol); '
                             'default: the method estimates it')
    parser.add_argument('--missing', type=float, default=0.0, metavar='FRACTION',
                        help='hide this fraction of observations in contiguous runs (default 0)')
    parser.add_argument('--seed', type=int, default=0, help='seed of --missing (default 0)')
    parser.add_argument('--json', action='store_true', help='print one JSON object with the table and every file')
    return parser


def main(argv=None):
    """Entry point; returns the exit status (0, or 2 when any input was bad)."""
    args = build_parser().parse_args(argv)
    if not 0.0 <= args.missing < 1.0:
        print(f'{PROG}: --missing must be in [0, 1), got {args.missing}', file=sys.stderr)
        return EXIT_BAD_INPUT
    if not os.path.isdir(args.dir):
        print(error_line(PROG, args.dir, 'not a directory'), file=sys.stderr)
        return EXIT_BAD_INPUT
    paths = sorted(os.path.join(args.dir, f) for f in os.listdir(args.dir) if f.endswith(PATTERN_SUFFIX))
    if not paths:
        print(error_line(PROG, args.dir, f'no *{PATTERN_SUFFIX} files'), file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        make = segmenter_factory(args.method)
    except MethodUnavailable as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    status = 0
    rows = []
    with Progress(len(paths), PROG, enabled=False if args.json else None) as bar:
        for index, path in enumerate(paths):
            try:
                traj = load_trajectories(path)
                if traj.truth is None:
                    raise TrajectoryFileError("no truth labels 's'")
                if args.missing > 0:
                    traj.X = drop_runs(traj.X, args.missing, rng=[args.seed, index])
                result = segment_one(traj, make, from_truth=args.n_objects_from_truth)
            except TrajectoryFileError as exc:
                bar.write(error_line(PROG, path, exc))
                status = EXIT_BAD_INPUT
                bar.update(note=os.path.basename(path))
                continue
            rows.append({'file': path, 'error': result['error'], 'seconds': result['seconds'],
                         'n_objects': result['n_objects'], 'n_objects_truth': result['n_objects_truth']})
            bar.update(note=os.path.basename(path))
    table = summarize(rows)
    protocol = 'number of motions given' if args.n_objects_from_truth else 'number of motions estimated'
    if args.missing > 0:
        protocol += f', {100 * args.missing:.0f} % missing (seed {args.seed})'
    if args.json:
        print(json.dumps({'method': args.method, 'dir': args.dir,
                          'n_objects_from_truth': args.n_objects_from_truth,
                          'missing': args.missing, 'seed': args.seed,
                          'table': table, 'files': rows}))
    else:
        print(format_table(table, args.method, protocol))
    return status


if __name__ == '__main__':
    sys.exit(main())
