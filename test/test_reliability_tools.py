"""Bad input to ms-segment and ms-replay beyond test_cli_segment / test_replay: every bad file one
stderr line naming it and the problem, exit status 2, no traceback; the good files still answered."""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from ms_ros.cli import replay, segment
from test_cli_segment import homogeneous
from test_sim import rigid_scene


@pytest.fixture(scope='module')
def scene():
    return rigid_scene(2, points=40, seed=3)


def _segment(capsys, *argv):
    status = segment.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert 'Traceback' not in err
    return status, [json.loads(line) for line in out.splitlines()], err.splitlines()


def _mat(path, **arrays):
    scipy.io.savemat(path, arrays)
    return path


def test_nan_as_not_observed_is_valid_input(scene, tmp_path, capsys):
    X, truth = scene
    P = homogeneous(X)
    gaps = P.copy()
    gaps[:, np.random.default_rng(0).random(P.shape[1:]) < 0.3] = np.nan      # 30 % unobserved
    one_lost = P.copy()
    one_lost[:, 5, :] = np.nan                                                  # never observed
    nan_frame = P.copy()
    nan_frame[:, :, 3] = np.nan                                                 # a frame lost
    files = [_mat(tmp_path / f'{n}.mat', y=a, s=truth + 1)
             for n, a in (('gaps', gaps), ('one_lost', one_lost), ('nan_frame', nan_frame))]
    status, results, errors = _segment(capsys, *files, '--json')
    assert status == 0 and errors == []
    assert [r['file'] for r in results] == [str(f) for f in files]
    for r in results:
        assert len(r['labels']) == X.shape[1]                 # every trajectory gets a label
    gaps_r, lost_r, frame_r = results
    assert gaps_r['error'] < 0.05 and frame_r['error'] == 0.0
    assert lost_r['labels'][5] == -1                          # -1 where none can be given
    rest = np.delete(np.array(lost_r['labels']), 5)
    assert segment.misclassification(rest, np.delete(truth, 5)) == 0.0


def test_bad_files_in_one_batch_each_one_line_the_good_ones_answered(scene, tmp_path, capsys):
    X, truth = scene
    P = homogeneous(X)
    good = _mat(tmp_path / 'good.mat', y=P, s=truth + 1)
    data = good.read_bytes()
    rng = np.random.default_rng(7)
    cases = [
        (_mat(tmp_path / 'single2d.mat', y=P[:, :, 0]), "'y' has shape (3, 80): a single frame"),
        (_mat(tmp_path / 'cell.mat', y=np.array([np.ones(3), 'a'], dtype=object)), "'y' is not a numeric array"),
        (_mat(tmp_path / 'complex.mat', y=P + 1j), "'y' is not a numeric array"),
        (_mat(tmp_path / 'at_infinity.mat', y=P * [[[1]], [[1]], [[0]]]), 'no observed coordinates'),
        (_mat(tmp_path / 'no_points.mat', y=np.zeros((3, 0, 5))), 'no observed coordinates'),
        (_mat(tmp_path / 'ninf.mat', y=np.where(np.arange(P.size).reshape(P.shape) == 7, -np.inf, P)),
         "'y' contains infinite values"),
    ]
    np.savez(tmp_path / 'wrong_key.npz', q=P)
    cases.append((tmp_path / 'wrong_key.npz', "no coordinate array 'x' or 'y' (keys found: q)"))
    np.savez(tmp_path / 'strings.npz', y=np.array(['a', 'b']))
    cases.append((tmp_path / 'strings.npz', "'y' is not a numeric array"))
    for name, blob in (('cut60.mat', data[: int(0.6 * len(data))]), ('empty.mat', b''),
                       ('header_then_junk.mat', data[:128] + rng.bytes(3000)),
                       ('hdf5_junk.mat', b'\x89HDF\r\n\x1a\n' + bytes(2000)),
                       *((f'random{i}.mat', rng.bytes(int(rng.integers(1, 5000)))) for i in range(12))):
        (tmp_path / name).write_bytes(blob)
        cases.append((tmp_path / name, 'not a readable MATLAB file'))
    (tmp_path / 'adir.mat').mkdir()
    cases.append((tmp_path / 'adir.mat', 'is a directory'))
    paths = [c[0] for c in cases]
    half = len(paths) // 2
    status, results, errors = _segment(capsys, *paths[:half], good, *paths[half:], good, '--json')
    assert status == 2
    assert [r['file'] for r in results] == [str(good)] * 2 and results[0]['error'] == 0.0
    assert len(errors) == len(cases)
    for line, (path, problem) in zip(errors, cases):
        assert line.startswith(f'ms-segment: {path}: ') and problem in line, line
        assert len(line) < 300


@pytest.mark.parametrize('method', ['sim', 'factorization', 'pda-affine', 'pda-fundamental'])
def test_too_few_points_are_answered_or_refused_in_one_line(scene, tmp_path, capsys, method):
    X, truth = scene
    P = homogeneous(X)
    three = _mat(tmp_path / 'three.mat', y=P[:, :3])
    two_frames = _mat(tmp_path / 'two_frames.mat', y=P[:, :, :2], s=truth + 1)
    status, results, errors = _segment(capsys, three, two_frames, '--method', method, '--json')
    answered = {r['file']: r for r in results}
    assert str(two_frames) in answered and len(answered[str(two_frames)]['labels']) == X.shape[1]
    if str(three) in answered:                 # the method can label three points ...
        assert status == 0 and errors == []
        labels = answered[str(three)]['labels']
        assert len(labels) == 3 and all(-1 <= lab < 3 for lab in labels)
    else:                                      # ... or says in one line why not
        assert status == 2 and len(errors) == 1
        assert errors[0].startswith(f'ms-segment: {three}: ') and 'features' in errors[0]


def test_console_script_mixed_batch_in_a_subprocess(scene, tmp_path):
    X, truth = scene
    good = _mat(tmp_path / 'good.mat', y=homogeneous(X), s=truth + 1)
    junk = tmp_path / 'junk.mat'
    junk.write_bytes(np.random.default_rng(1).bytes(777))
    allnan = _mat(tmp_path / 'allnan.mat', y=np.full((3, 10, 5), np.nan))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.run([sys.executable, '-m', 'ms_ros.cli.segment', str(junk), str(good), str(allnan)],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    first, second = proc.stderr.splitlines()
    assert first.startswith(f'ms-segment: {junk}: not a readable MATLAB file (')
    assert second == f'ms-segment: {allnan}: no observed coordinates (all NaN)'
    assert proc.stdout.startswith(f'{good}: 2 objects')


# -- ms-replay --------------------------------------------------------------------------------
def _replay(capsys, *argv):
    code = replay.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope='module')
def bad_bags(tmp_path_factory, repo_root):
    d = tmp_path_factory.mktemp('bags')
    src = repo_root / 'bags' / 'two_bodies'
    mcap = next(src.glob('*.mcap')).read_bytes()
    feats = next((repo_root / 'bags' / 'three_bodies_features').glob('*.mcap')).read_bytes()
    rng = np.random.default_rng(0)
    (d / 'random.mcap').write_bytes(rng.bytes(5000))
    (d / 'empty.mcap').write_bytes(b'')
    (d / 'random.bag').write_bytes(rng.bytes(5000))
    (d / 'head.mcap').write_bytes(mcap[:100])
    (d / 'features_cut60.mcap').write_bytes(feats[: int(0.6 * len(feats))])
    shutil.copytree(src, d / 'no_mcap')
    next((d / 'no_mcap').glob('*.mcap')).unlink()
    shutil.copytree(src, d / 'bad_metadata')
    (d / 'bad_metadata' / 'metadata.yaml').write_text('::: not yaml [')
    shutil.copytree(src, d / 'dir_cut60')
    m = next((d / 'dir_cut60').glob('*.mcap'))
    m.write_bytes(mcap[: int(0.6 * len(mcap))])
    (d / 'empty_dir').mkdir()
    return d


@pytest.mark.parametrize('name, problem', [
    ('random.mcap', 'cannot read bag'), ('empty.mcap', 'cannot read bag'),
    ('random.bag', 'cannot read bag'), ('head.mcap', 'truncated'),
    ('features_cut60.mcap', 'truncated'), ('dir_cut60', 'truncated'),
    ('no_mcap', 'missing'), ('bad_metadata', 'cannot read bag'),
    ('empty_dir', 'not a rosbag2 directory')])
def test_replay_unreadable_bags_one_line(capsys, bad_bags, name, problem):
    code, out, err = _replay(capsys, bad_bags / name, '--out', bad_bags / f'{name}_out', '--json')
    assert code == 2 and out == '' and 'Traceback' not in err
    assert err.count('\n') == 1 and err.startswith(f'ms-replay: {bad_bags / name}') and problem in err, err
    # Decoders quote the bytes they choke on: the line stays short for random data.
    assert len(err) < 300
    assert not (bad_bags / f'{name}_out').exists()          # nothing half-written
