"""The metric carried from window fit to window fit (ms_ros.core.metric_fusion)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.core import metric_fusion
from ms_ros.core.shape_motion import ObjectMotion, _rotations_from_rows


def _box(rng, n=80, size=(1.0, 0.9, 0.8)):
    return (rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array(size)).T      # (3, n)


def _motion(R, shape, scales=None):
    F = R.shape[0]
    scales = np.ones(F) if scales is None else scales
    t = np.column_stack([np.zeros((F, 2)), 1.0 / scales])
    return ObjectMotion(rotations=R, translations=t, shape=shape, rank=3, degenerate='general',
                        scales=scales, residual=0.3)


def test_the_old_shapes_metric_is_read_in_the_new_shapes_axes():
    rng = np.random.default_rng(1)
    P = _box(rng)
    ids = np.arange(P.shape[1])
    Q = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    # The new fit saw depth (its z) twice as deep as the old one did, in other axes.
    S_new = Q @ np.diag([1.0, 1.0, 2.0]) @ P + np.array([[3.0], [-1.0], [0.5]])
    K = metric_fusion.old_metric(ids, P, ids, S_new)
    w, E = np.linalg.eigh(K)
    assert np.linalg.det(K) == pytest.approx(1.0)
    assert w[0] / w[-1] == pytest.approx(0.25, rel=1e-6)       # |x|^2 of the old: z counts 1/4
    assert abs(E[:, 0] @ (Q @ [0.0, 0.0, 1.0])) == pytest.approx(1.0, abs=1e-6)


def test_too_few_shared_points_or_a_thin_shared_set_give_no_metric():
    rng = np.random.default_rng(2)
    P = _box(rng)
    ids = np.arange(P.shape[1])
    assert metric_fusion.old_metric(ids[:5], P[:, :5], ids, P) is None
    rod = _box(rng, size=(1.9, 0.22, 0.22))
    assert metric_fusion.old_metric(ids, rod, ids, rod) is None
    assert metric_fusion.old_metric(ids, P, ids + 1000, P) is None


def test_a_distorted_fit_takes_the_metric_of_a_heavier_shape_before_it():
    rng = np.random.default_rng(3)
    P = _box(rng)
    ids = np.arange(P.shape[1])
    F = 20
    R_true = Rotation.from_rotvec(np.outer(np.arange(F), [0.006, 0.009, -0.004])).as_matrix()
    # A fit that halved the depth: the same images, from rows made to match.
    D = np.diag([1.0, 1.0, 0.5])
    rows = R_true[:, :2] @ np.linalg.inv(D)
    R_d, _ = _rotations_from_rows(np.concatenate([rows[:, 0], rows[:, 1]], axis=0))
    distorted = _motion(R_d, D @ P)
    K = metric_fusion.old_metric(ids, P, ids, distorted.shape)
    fused, weight = metric_fusion.fuse(distorted, K, 1e9, 1.0, 'orthographic')
    assert weight == pytest.approx(metric_fusion.FORGET * 1e9 + 1.0)
    turn = Rotation.from_matrix(fused.rotations[-1] @ fused.rotations[0].T).magnitude()
    true_turn = Rotation.from_matrix(R_true[-1] @ R_true[0].T).magnitude()
    distorted_turn = Rotation.from_matrix(R_d[-1] @ R_d[0].T).magnitude()
    assert abs(turn - true_turn) < 1e-3 < abs(distorted_turn - true_turn)
    # Its shape is the true one up to a rotation.
    assert metric_fusion.old_metric(ids, P, ids, fused.shape) == pytest.approx(np.eye(3), abs=1e-6)
    # With no shape before it, or an equal weight on its own metric, the fit stands as it was.
    assert metric_fusion.fuse(distorted, None, 5.0, 1.0)[0] is distorted
    same, _ = metric_fusion.fuse(distorted, np.eye(3), 5.0, 1.0, 'orthographic')
    assert np.allclose(same.rotations, distorted.rotations) and np.allclose(same.shape, distorted.shape)
