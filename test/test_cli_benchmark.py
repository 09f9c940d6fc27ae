"""ms-benchmark: the standard table, JSON, bad files in the folder, and the dev-set accuracy."""
import json
import shutil

import numpy as np
import pytest
import scipy.io

from ms_ros.cli import benchmark
from ms_ros.cli.progress import Progress
from test_cli_segment import homogeneous
from test_sim import rigid_scene


def run(argv, capsys):
    status = benchmark.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture
def bench_dir(tmp_path):
    """Two 2-body and one 3-body synthetic sequence in the Hopkins layout."""
    for name, n, seed in [('a', 2, 1), ('b', 2, 2), ('c', 3, 3)]:
        X, truth = rigid_scene(n, points=30, seed=seed)
        scipy.io.savemat(tmp_path / f'{name}_truth.mat', {'y': homogeneous(X), 's': truth[:, None] + 1})
    (tmp_path / 'ignored.mat').write_bytes(b'not a truth file, not matched by *_truth.mat')
    return tmp_path


def test_table_and_json(bench_dir, capsys):
    status, out, err = run([bench_dir, '--n-objects-from-truth'], capsys)
    assert status == 0 and err == ''
    lines = out.splitlines()
    assert lines[0] == 'method sim, number of motions given'
    assert lines[2].split() == ['2', 'motions', '2', '0.00', '%', '0.00', '%']
    assert lines[3].split() == ['3', 'motions', '1', '0.00', '%', '0.00', '%']
    assert lines[4].split()[:2] == ['all', '3']
    assert lines[5].startswith('seconds per sequence: mean ')
    status, out, err = run([bench_dir, '--json'], capsys)
    assert status == 0 and err == ''
    record = json.loads(out)
    assert record['table']['all'] == {'sequences': 3, 'mean': 0.0, 'median': 0.0}
    assert [f['n_objects'] for f in record['files']] == [2, 2, 3]
    assert record['table']['seconds']['median'] > 0


def test_missing_data_protocol_is_reproducible(bench_dir, capsys):
    _, first, _ = run([bench_dir, '--json', '--n-objects-from-truth', '--missing', '0.3', '--seed', '4'], capsys)
    _, again, _ = run([bench_dir, '--json', '--n-objects-from-truth', '--missing', '0.3', '--seed', '4'], capsys)
    a, b = json.loads(first), json.loads(again)
    assert [f['error'] for f in a['files']] == [f['error'] for f in b['files']]
    assert a['missing'] == 0.3 and a['table']['all']['mean'] <= 0.05


def test_bad_file_in_the_folder(bench_dir, capsys):
    (bench_dir / 'zz_truth.mat').write_bytes(np.random.default_rng(1).bytes(500))
    scipy.io.savemat(bench_dir / 'nolabels_truth.mat', {'y': np.ones((3, 10, 5))})
    status, out, err = run([bench_dir, '--json'], capsys)
    assert status == 2
    assert err.splitlines() == [
        f"ms-benchmark: {bench_dir / 'nolabels_truth.mat'}: no truth labels 's'",
        f"ms-benchmark: {bench_dir / 'zz_truth.mat'}: not a readable MATLAB file "
        + err.splitlines()[1].split('not a readable MATLAB file ')[1],
    ]
    assert json.loads(out)['table']['all']['sequences'] == 3


def test_folder_errors(tmp_path, capsys):
    status, out, err = run([tmp_path / 'nope'], capsys)
    assert status == 2 and err == f"ms-benchmark: {tmp_path / 'nope'}: not a directory\n"
    status, out, err = run([tmp_path], capsys)
    assert status == 2 and err == f'ms-benchmark: {tmp_path}: no *_truth.mat files\n'


class FakeTty:
    def __init__(self, tty):
        self.tty, self.text = tty, ''

    def isatty(self):
        return self.tty

    def write(self, text):
        self.text += text

    def flush(self):
        pass


def test_progress_bar_only_on_a_terminal():
    quiet = FakeTty(False)
    with Progress(4, 'x', stream=quiet) as bar:
        bar.update()
        bar.write('an error line')
    assert quiet.text == 'an error line\n'
    tty = FakeTty(True)
    with Progress(4, 'x', stream=tty) as bar:
        bar.update(2)
        assert '[' + '#' * 15 + '.' * 15 + '] 2/4' in bar.line()
    assert '2/4' in tty.text and tty.text.endswith('\r\x1b[K')
    forced_off = FakeTty(True)
    with Progress(4, stream=forced_off, enabled=False) as bar:
        bar.update()
    assert forced_off.text == ''


def test_hopkins_dev_benchmark_with_n_given(hopkins_dir, capsys):
    status, out, err = run([hopkins_dir, '--n-objects-from-truth', '--json'], capsys)
    assert status == 0
    table = json.loads(out)['table']
    assert table['all']['sequences'] == len(list(hopkins_dir.glob('*_truth.mat')))
    assert table['all']['mean'] <= 0.01
    assert table['3']['mean'] <= 0.025


def test_hopkins_subset_with_missing_data(hopkins_dir, tmp_path, capsys):
    # Every fourth dev file keeps this test short; the full protocol is the benchmark command.
    for path in sorted(hopkins_dir.glob('*_truth.mat'))[::4]:
        shutil.copy(path, tmp_path / path.name)
    status, out, _ = run([tmp_path, '--n-objects-from-truth', '--missing', '0.3', '--json'], capsys)
    assert status == 0
    assert json.loads(out)['table']['all']['mean'] <= 0.05
