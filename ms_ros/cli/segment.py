"""ms-segment: batch segmentation of Hopkins155-style trajectory files (.mat / .npz).

    ms-segment PATH... [--method M] [--n-objects K | --n-objects-from-truth] [--json]

One line per file on stdout (JSON with --json); bad files give one line on stderr naming the
file and the problem, the others are still processed, and the exit status is then 2.
"""
import argparse
import json
import sys
import time

import numpy as np

from ms_ros.core import registry
from ms_ros.core.io import TrajectoryFileError, load_trajectories
from ms_ros.core.metrics import misclassification

PROG = 'ms-segment'
EXIT_BAD_INPUT = 2


class MethodUnavailable(RuntimeError):
    """The requested method's module is not installed (yet)."""


def segmenter_factory(method):
    """A function n_objects -> new unfitted estimator; MethodUnavailable when it cannot load."""
    try:
        cls = registry.segmenter_class(method)
    except ImportError as exc:
        raise MethodUnavailable(f"method {method!r} is not available ({exc})") from None
    except AttributeError as exc:
        raise MethodUnavailable(f"method {method!r} is not available ({exc})") from None
    return lambda n_objects: cls(n_objects=n_objects)


def segment_one(traj, make, n_objects=None, from_truth=False):
    """Segment one loaded TrajectoryFile; dict with labels, n_objects, seconds and error.

    Raises TrajectoryFileError for input the method cannot use.
    """
    if from_truth:
        if traj.truth is None:
            raise TrajectoryFileError("no truth labels 's' for --n-objects-from-truth")
        n_objects = traj.n_objects_truth
    estimator = make(n_objects)
    start = time.perf_counter()
    try:
        labels = estimator.fit_predict(traj.X)
    except ValueError as exc:  # the method's own one-line complaint about this input
        raise TrajectoryFileError(str(exc).splitlines()[0] if str(exc) else 'rejected by the method') from None
    seconds = time.perf_counter() - start
    labels = np.asarray(labels).astype(int).ravel()
    result = {
        'labels': labels.tolist(),
        'n_objects': int(getattr(estimator, 'n_objects_', len(set(labels) - {-1}))),
        'seconds': seconds,
        'frames': int(traj.X.shape[0]),
        'trajectories': int(traj.X.shape[1]),
    }
    rank = getattr(estimator, 'rank_', None)
    if rank is not None:
        result['rank'] = int(rank)
    if traj.truth is not None:
        result['n_objects_truth'] = traj.n_objects_truth
        result['error'] = misclassification(labels, traj.truth)
    return result


def human_line(path, result):
    """One short line for a terminal reader."""
    text = (f"{path}: {result['n_objects']} objects, {result['trajectories']} trajectories x "
            f"{result['frames']} frames, {1e3 * result['seconds']:.1f} ms")
    if 'error' in result:
        text += f", error {100 * result['error']:.2f} % (truth {result['n_objects_truth']} objects)"
    return text


def error_line(prog, path, problem):
    """The one-line message for a file that could not be used."""
    return f'{prog}: {path}: {problem}'


def build_parser():
    """Command-line interface of DESIGN.md."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument('paths', nargs='+', metavar='PATH', help='.mat or .npz trajectory files')
    parser.add_argument('--method', default=registry.DEFAULT_METHOD, choices=list(registry.METHODS),
                        help=f'segmentation method (default {registry.DEFAULT_METHOD})')
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--n-objects', type=int, metavar='K', help='number of objects (default: estimate)')
    group.add_argument('--n-objects-from-truth', action='store_true',
                       help="use the number of distinct labels in 's' (the benchmark protocol)")
    parser.add_argument('--json', action='store_true', help='one JSON object per line per file')
    return parser


def main(argv=None):
    """Entry point; returns the exit status (0, or 2 when any input was bad)."""
    args = build_parser().parse_args(argv)
    if args.n_objects is not None and args.n_objects < 1:
        print(f'{PROG}: --n-objects must be at least 1, got {args.n_objects}', file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        make = segmenter_factory(args.method)
    except MethodUnavailable as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    status = 0
    for path in args.paths:
        try:
            traj = load_trajectories(path)
            result = segment_one(traj, make, args.n_objects, args.n_objects_from_truth)
        except TrajectoryFileError as exc:
            print(error_line(PROG, path, exc), file=sys.stderr, flush=True)
            status = EXIT_BAD_INPUT
            continue
        if args.json:
            print(json.dumps({'file': path, 'method': args.method, **result}), flush=True)
        else:
            print(human_line(path, result), flush=True)
    return status


if __name__ == '__main__':
    sys.exit(main())
