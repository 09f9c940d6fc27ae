"""SegmenterProcess: an OnlineSegmenter in a child process gives what it gives in line."""
import numpy as np
import pytest

from ms_ros.core.online import OnlineSegmenter
from ms_ros.core.segmenter_process import SegmenterProcess
from test_online import make_scene

KWARGS = dict(background='off', run_every=1, F=20, min_frames=8, first_model_fits=1)


def test_same_labels_and_poses_as_in_line_and_the_state_the_node_reads():
    scene = make_scene(n_frames=40, seed=5, points=(60, 50), enter=(0, 0), leave=(None, None))
    local, child = OnlineSegmenter(**KWARGS), SegmenterProcess(**KWARGS).check()
    try:
        assert child.F == 20 and child.min_frames == 8 and child.first_model_fits == 1
        n = 0
        for f in range(40):
            args = (scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
            a, b = local.process(*args), child.process(*args)
            assert (a is None) == (b is None)
            assert child.window.fill == local.window.fill
            if a is None:
                continue
            n += 1
            assert np.array_equal(a.ids, b.ids) and np.array_equal(a.labels, b.labels)
            assert np.array_equal(a.object_ids, b.object_ids)
            assert np.array_equal(a.rotations, b.rotations) and np.array_equal(a.translations, b.translations)
        assert n == 40 - 8 + 1
        # A frame repeating the last stamp is dropped there and counted here.
        child.process(scene.ids[-1], scene.u[-1], scene.v[-1], None, scene.stamps[-1])
        assert child.dropped['duplicate_stamp'] == 1 and child.segmenter_errors == 0
        child.reset()
        assert child.window.fill == 0
    finally:
        local.close()
        child.close()


def test_bad_parameters_are_a_value_error_and_a_dead_child_is_started_again():
    with pytest.raises(ValueError, match='run_every'):
        SegmenterProcess(**dict(KWARGS, run_every=0)).check()
    scene = make_scene(n_frames=30, seed=6, points=(60, 50), enter=(0, 0), leave=(None, None))
    child = SegmenterProcess(**KWARGS).check()
    try:
        for f in range(10):
            child.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f])
        child._child._proc.kill()
        child._child._proc.wait()
        with pytest.raises(RuntimeError, match='segmenter process exited.*restarted'):
            child.process(scene.ids[10], scene.u[10], scene.v[10], None, scene.stamps[10])
        # The new child starts from an empty window, and labels come once it holds min_frames.
        out = [child.process(scene.ids[f], scene.u[f], scene.v[f], None, scene.stamps[f]) for f in range(11, 30)]
        assert out[6] is None and all(o is not None for o in out[7:])
    finally:
        child.close()
