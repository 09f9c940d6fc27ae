import numpy as np
import pytest

from ms_ros.core.reacquisition import LostTrackMemory


def _frame(memory, ids, uv, labels):
    ids = np.asarray(ids, np.int64)
    uv = np.asarray(uv, float).reshape(-1, 2)
    memory.observe(ids, uv[:, 0], uv[:, 1])
    taken = memory.inherited(ids)
    memory.record(ids, uv[:, 0], uv[:, 1], labels)
    return taken


def test_a_corner_redetected_where_a_lost_track_went_takes_its_label():
    m = LostTrackMemory(radius=3.0, frames=3)
    # Track 1 (object 7) moves 2 px right per frame; track 2 (object 4) stays.
    _frame(m, [1, 2], [[10, 10], [50, 50]], [7, 4])
    _frame(m, [1, 2], [[12, 10], [50, 50]], [7, 4])
    # Track 1 is lost; two frames later a new corner (id 9) appears where it would be (16, 10),
    # 1 px off; another (id 10) appears 10 px from anything lost.
    _frame(m, [2], [[50, 50]], [4])
    taken = _frame(m, [2, 9, 10], [[50, 50], [17, 10], [30, 30]], [4, -1, -1])
    assert taken.tolist() == [-1, 7, -1]
    # The label stays with the new id while it lives, and goes with it.
    assert _frame(m, [2, 9], [[50, 50], [19, 10]], [4, 7]).tolist() == [-1, 7]
    assert _frame(m, [2], [[50, 50]], [4]).tolist() == [-1]
    assert m.inherited(np.array([9])).tolist() == [-1]


def test_velocities_are_matched_by_id_when_ids_come_unsorted():
    m = LostTrackMemory(radius=3.0, frames=3)
    # Ids in tracker order, not ascending: 8 moves 4 px right a frame, 3 stays, 5 moves down.
    _frame(m, [8, 3, 5], [[10, 10], [50, 50], [90, 10]], [1, 2, 3])
    _frame(m, [8, 3, 5], [[14, 10], [50, 50], [90, 14]], [1, 2, 3])
    _frame(m, [3, 8, 5], [[50, 50], [18, 10], [90, 18]], [2, 1, 3])
    # Track 8 is lost; a corner where its own velocity takes it (26, 10 two frames on) takes
    # its label. With another track's velocity it would be predicted 8 px away.
    _frame(m, [5, 3], [[90, 22], [50, 50]], [3, 2])
    taken = _frame(m, [5, 3, 20], [[90, 26], [50, 50], [26.5, 10]], [3, 2, -1])
    assert taken.tolist() == [-1, -1, 1]


def test_a_lost_track_is_forgotten_after_its_frames_and_given_to_one_corner_only():
    m = LostTrackMemory(radius=3.0, frames=2)
    _frame(m, [1, 2], [[10, 10], [80, 80]], [3, 5])
    _frame(m, [2], [[80, 80]], [5])                     # track 1 lost (last seen frame 1)
    # Two new corners near track 1's place: only the nearer takes its label.
    assert _frame(m, [2, 5, 6], [[80, 80], [11, 10], [12.5, 10]], [5, -1, -1]).tolist() == [-1, 3, -1]
    _frame(m, [2, 5, 6], [[80, 80], [11, 10], [12.5, 10]], [5, 3, -1])
    _frame(m, [5, 6], [[11, 10], [12.5, 10]], [3, -1])   # track 2 lost (last seen frame 4)
    for _ in range(2):
        _frame(m, [5, 6], [[11, 10], [12.5, 10]], [3, -1])
    # Three frames after track 2 was last seen, a corner on its place finds nothing (frames=2).
    assert _frame(m, [5, 6, 11], [[11, 10], [12.5, 10], [80, 80]], [3, -1, -1]).tolist() == [3, -1, -1]


def test_unlabelled_lost_tracks_leave_nothing_and_reset_forgets():
    m = LostTrackMemory(radius=3.0)
    _frame(m, [1, 2], [[10, 10], [40, 40]], [-1, 2])
    _frame(m, [], [], [])
    assert _frame(m, [3, 4], [[10, 10], [40, 40]], [-1, -1]).tolist() == [-1, 2]
    m.reset()
    assert m.inherited(np.array([4])).tolist() == [-1]


def test_reacquire_confidence_must_be_a_probability():
    from ms_ros.core.online import OnlineSegmenter
    with pytest.raises(ValueError, match='reacquire_confidence'):
        OnlineSegmenter(reacquire_confidence=1.0)
