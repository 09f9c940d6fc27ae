"""SlidingWindow: ring buffer of feature tracks, bad input dropped and counted."""
import numpy as np
import pytest

from ms_ros.core.window import SlidingWindow, clean_frame


def push_frame(win, f, ids, stamp=None):
    ids = np.asarray(ids)
    return win.push(ids, ids * 10.0 + f, ids * 100.0 + f, np.full(ids.size, 0.5),
                    stamp=(f + 1) * 1000 if stamp is None else stamp)


def test_tracks_come_and_go_and_columns_follow_ids():
    win = SlidingWindow(F=3)
    push_frame(win, 0, [5, 2, 9])
    push_frame(win, 1, [9, 7])
    X = win.X
    assert win.fill == 2
    np.testing.assert_array_equal(win.ids, [2, 5, 7, 9])
    assert X.shape == (2, 4, 2)
    np.testing.assert_array_equal(X[0, :, 0], [20.0, 50.0, np.nan, 90.0])
    np.testing.assert_array_equal(X[1, :, 0], [np.nan, np.nan, 71.0, 91.0])
    np.testing.assert_array_equal(X[1, :, 1], [np.nan, np.nan, 701.0, 901.0])
    np.testing.assert_array_equal(win.run_lengths(), [0, 0, 1, 2])
    push_frame(win, 2, [9])
    push_frame(win, 3, [9, 1])
    # Frame 0 left the window: ids 2 and 5 are gone, 7 (seen in frame 1) too after frame 1 leaves.
    np.testing.assert_array_equal(win.ids, [1, 7, 9])
    push_frame(win, 4, [9, 1])
    np.testing.assert_array_equal(win.ids, [1, 9])
    np.testing.assert_array_equal(win.X[:, 1, 0], [92.0, 93.0, 94.0])
    np.testing.assert_array_equal(win.stamps, [3000, 4000, 5000])
    np.testing.assert_array_equal(win.run_lengths(), [2, 3])
    np.testing.assert_array_equal(win.sigma, [0.5, 0.5])


def test_capacity_grows_beyond_initial():
    win = SlidingWindow(F=4, initial_capacity=2)
    for f in range(6):
        push_frame(win, f, np.arange(f * 50, f * 50 + 100))
    X = win.X
    assert X.shape == (4, 250, 2)
    np.testing.assert_array_equal(win.ids, np.arange(100, 350))
    col = np.searchsorted(win.ids, 260)     # in frames 4 and 5 only (ids 200..299, 250..349)
    np.testing.assert_array_equal(X[:, col, 0], [np.nan, np.nan, 2604.0, 2605.0])


def test_duplicate_stamp_dropped_and_time_jump_resets():
    win = SlidingWindow(F=5)
    push_frame(win, 0, [1, 2], stamp=100)
    check = push_frame(win, 1, [1, 2], stamp=100)
    assert not check.accepted and win.dropped['duplicate_stamp'] == 1 and win.fill == 1
    push_frame(win, 2, [1, 2], stamp=200)
    assert win.fill == 2
    check = push_frame(win, 3, [3], stamp=50)      # the bag looped
    assert check.accepted and win.dropped['reset'] == 1
    assert win.fill == 1
    np.testing.assert_array_equal(win.ids, [3])


def test_nonfinite_and_duplicate_ids_dropped_and_counted():
    ids = np.array([1, 2, 2, 3, 4])
    u = np.array([1.0, 2.0, 2.5, np.nan, 4.0])
    v = np.array([1.0, 2.0, 2.5, 3.0, np.inf])
    kept_ids, ku, kv, ks, counts = clean_frame(ids, u, v, [0.5, -1, 1, 1, 1])
    np.testing.assert_array_equal(kept_ids, [1])
    assert counts == {'nonfinite': 2, 'duplicate_id': 2}
    win = SlidingWindow(F=3)
    win.push(ids, u, v, None, stamp=1)
    assert win.dropped['nonfinite'] == 2 and win.dropped['duplicate_id'] == 2
    np.testing.assert_array_equal(win.ids, [1])
    assert np.isnan(win.sigma[0])          # no sigma reported
    check = win.push([7], [np.nan], [1.0], stamp=2)
    assert not check.accepted and win.dropped['empty'] == 1 and win.fill == 1


def test_bad_lengths_and_window_size_refused():
    with pytest.raises(ValueError, match='differ in length'):
        clean_frame([1, 2], [1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match='F must be'):
        SlidingWindow(F=0)
