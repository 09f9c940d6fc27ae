"""ms-segment: JSON and text output, truth protocol, and one-line errors for bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from ms_ros.cli import segment
from ms_ros.core.io import TrajectoryFileError, load_trajectories, trajectories_from_homogeneous
from test_sim import rigid_scene


def homogeneous(X):
    """X (F, N, 2) -> Hopkins layout 3 x N x F."""
    P = np.ones((3, X.shape[1], X.shape[0]))
    P[:2] = np.transpose(X, (2, 1, 0))
    return P


@pytest.fixture
def scene_files(tmp_path):
    """A .mat with pixel y and truth, an .npz with x only and no truth, of one 2-body scene."""
    X, truth = rigid_scene(2, points=40, seed=3)
    mat = tmp_path / 'scene_truth.mat'
    scipy.io.savemat(mat, {'y': homogeneous(X), 'x': homogeneous(X / 500.0), 's': (truth + 1)[:, None]})
    npz = tmp_path / 'scene.npz'
    np.savez(npz, x=homogeneous(X))
    return X, truth, mat, npz


def run(argv, capsys):
    status = segment.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_json_line_per_file_with_error_against_truth(scene_files, capsys):
    X, truth, mat, npz = scene_files
    status, out, err = run([mat, npz, '--json', '--n-objects-from-truth'], capsys)
    lines = out.splitlines()
    # The .npz has no truth: --n-objects-from-truth cannot be honoured for it.
    assert status == 2 and len(lines) == 1
    assert err.strip() == f"ms-segment: {npz}: no truth labels 's' for --n-objects-from-truth"
    record = json.loads(lines[0])
    assert record['file'] == str(mat) and record['method'] == 'sim'
    assert len(record['labels']) == X.shape[1] and record['n_objects'] == 2
    assert record['error'] == 0.0 and 0 < record['seconds'] < 5


def test_estimated_and_given_numbers_of_objects(scene_files, capsys):
    X, truth, mat, npz = scene_files
    status, out, _ = run([npz, mat, '--json'], capsys)
    assert status == 0
    first, second = (json.loads(line) for line in out.splitlines())
    assert 'error' not in first and first['n_objects'] == 2
    assert second['error'] == 0.0
    status, out, _ = run([npz, '--json', '--n-objects', '3'], capsys)
    assert status == 0 and json.loads(out)['n_objects'] == 3


def test_human_line(scene_files, capsys):
    _, _, mat, _ = scene_files
    status, out, _ = run([mat], capsys)
    assert status == 0
    assert out.startswith(f'{mat}: 2 objects, 80 trajectories x 20 frames,') and 'error 0.00 %' in out


def test_pixel_coordinates_preferred_and_nan_kept(scene_files, tmp_path):
    X, _, mat, npz = scene_files
    traj = load_trajectories(mat)
    assert traj.key == 'y' and np.allclose(traj.X, X)
    assert load_trajectories(npz).key == 'x'
    P = homogeneous(X)
    P[:, 0, 3] = np.nan
    P[2, 1, 4] = 2.0
    Y = trajectories_from_homogeneous(P)
    assert np.isnan(Y[3, 0]).all() and np.allclose(Y[4, 1], X[4, 1] / 2.0)


def bad_inputs(tmp_path, X):
    """(path, expected problem) for every kind of bad input."""
    P = homogeneous(X)
    cases = []

    def mat(name, **arrays):
        path = tmp_path / name
        scipy.io.savemat(path, arrays)
        return path
    cases.append((tmp_path / 'missing.mat', 'no such file'))
    cases.append((mat('nokeys.mat', z=P), "no coordinate array 'x' or 'y' (keys found: z)"))
    cases.append((mat('shape.mat', y=P[:, :, 0].T), "'y' has shape (40, 3), expected 3 x N x F"))
    inf = P.copy()
    inf[0, 1, 1] = np.inf
    cases.append((mat('inf.mat', y=inf), "'y' contains infinite values"))
    cases.append((mat('oneframe.mat', y=P[:, :, :1]), '1 frame(s), need at least 2'))
    few = np.full_like(P, np.nan)
    few[:, 0] = P[:, 0]
    cases.append((mat('few.mat', y=few), 'only 1 feature(s) observed in 2 or more frames, need at least 2'))
    cases.append((mat('allnan.mat', y=np.full_like(P, np.nan)), 'no observed coordinates (all NaN)'))
    cases.append((mat('labels.mat', y=P, s=np.ones(3)), "'s' has 3 labels for 40 trajectories"))
    junk = tmp_path / 'junk.mat'
    junk.write_bytes(np.random.default_rng(0).bytes(1000))
    cases.append((junk, 'not a readable MATLAB file'))
    junk_npz = tmp_path / 'junk.npz'
    junk_npz.write_bytes(b'PK\x03\x04 truncated')
    cases.append((junk_npz, 'not a readable .npz file'))
    cases.append((tmp_path / 'notes.txt', "unknown file type '.txt', expected .mat or .npz"))
    (tmp_path / 'notes.txt').write_text('hello')
    return cases


def test_each_bad_file_gives_one_line_and_the_batch_goes_on(scene_files, tmp_path, capsys):
    X, _, mat, _ = scene_files
    cases = bad_inputs(tmp_path, X[:, :40])
    paths = [c[0] for c in cases]
    status, out, err = run(paths[:4] + [mat] + paths[4:] + ['--json'], capsys)
    assert status == 2
    assert [json.loads(line)['file'] for line in out.splitlines()] == [str(mat)]
    errors = err.splitlines()
    assert len(errors) == len(cases)
    for line, (path, problem) in zip(errors, cases):
        assert line.startswith(f'ms-segment: {path}: {problem}'), line
    assert 'Traceback' not in err


def test_io_errors_are_value_errors(tmp_path):
    with pytest.raises(TrajectoryFileError, match='no such file'):
        load_trajectories(tmp_path / 'none.npz')
    assert issubclass(TrajectoryFileError, ValueError)


def test_unavailable_method_is_one_clean_line(scene_files, capsys, monkeypatch):
    _, _, mat, _ = scene_files
    from ms_ros.core import registry
    monkeypatch.setitem(registry.METHODS, 'factorization', ('ms_ros.core.no_such_module', 'X'))
    status, out, err = run([mat, '--method', 'factorization'], capsys)
    assert status == 2 and out == ''
    assert len(err.splitlines()) == 1 and err.startswith("ms-segment: method 'factorization' is not available")


def test_console_script_in_a_subprocess(scene_files, tmp_path):
    _, _, mat, _ = scene_files
    missing = tmp_path / 'gone.mat'
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.run([sys.executable, '-m', 'ms_ros.cli.segment', str(missing), str(mat), '--json'],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert proc.stderr == f'ms-segment: {missing}: no such file\n'
    assert json.loads(proc.stdout)['error'] == 0.0
