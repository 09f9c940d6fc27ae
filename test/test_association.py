"""ObjectAssociator: stable ids by Hungarian matching on shared feature ids."""
import numpy as np
import pytest

from ms_ros.core.association import ObjectAssociator


def test_renamed_labels_keep_their_ids():
    assoc = ObjectAssociator(min_overlap=3)
    ids = np.arange(20)
    first = assoc.update(ids, np.repeat([0, 1], 10))
    np.testing.assert_array_equal(first, np.repeat([0, 1], 10))
    # Same objects, labels swapped by the segmenter, a few features replaced by new ones.
    ids2 = np.concatenate([np.arange(2, 20), [100, 101]])
    labels2 = np.concatenate([np.repeat([1, 0], [8, 10]), [1, 0]])
    second = assoc.update(ids2, labels2)
    np.testing.assert_array_equal(second, np.concatenate([np.repeat([0, 1], [8, 10]), [0, 1]]))


def test_new_object_gets_new_id_and_ids_are_never_reused():
    assoc = ObjectAssociator(min_overlap=3, memory=2)
    assoc.update(np.arange(10), np.zeros(10))                      # object 0
    out = assoc.update(np.arange(20), np.repeat([0, 1], 10))       # object 1 enters
    np.testing.assert_array_equal(np.unique(out), [0, 1])
    out = assoc.update(np.arange(10, 20), np.zeros(10))            # object 0 leaves
    np.testing.assert_array_equal(out, np.ones(10))
    for _ in range(3):                                              # object 0 forgotten
        assoc.update(np.arange(10, 20), np.zeros(10))
    out = assoc.update(np.arange(30, 40), np.zeros(10))            # unrelated features
    np.testing.assert_array_equal(out, np.full(10, 2))


def test_briefly_missed_object_gets_its_id_back():
    assoc = ObjectAssociator(min_overlap=3, memory=5)
    ids = np.arange(30)
    assoc.update(ids, np.repeat([0, 1, 2], 10))
    # One segmentation merges objects 1 and 2 ...
    merged = assoc.update(ids, np.repeat([0, 1, 1], [10, 10, 10]))
    assert merged[0] == 0 and merged[10] == merged[20]
    # ... the next splits them again: both old ids come back.
    out = assoc.update(ids, np.repeat([2, 0, 1], 10))
    np.testing.assert_array_equal(out, np.repeat([0, 1, 2], 10))


def test_small_overlap_is_not_an_identity_and_outliers_stay_unlabelled():
    assoc = ObjectAssociator(min_overlap=3)
    assoc.update(np.arange(10), np.zeros(10))
    # Only two features shared: below min_overlap, so a new object.
    out = assoc.update(np.array([0, 1, 50, 51, 52, 53]), np.array([0, 0, 0, 0, -1, 0]))
    np.testing.assert_array_equal(out, [1, 1, 1, 1, -1, 1])
    with pytest.raises(ValueError, match='3 feature ids for 2 labels'):
        assoc.update([1, 2, 3], [0, 0])


def test_overlap_matrix_is_one_to_one():
    assoc = ObjectAssociator(min_overlap=1, min_overlap_fraction=0.0)
    assoc.update(np.arange(10), np.zeros(10))
    # The object splits in two: the larger part keeps the id, the other is new.
    out = assoc.update(np.arange(10), np.repeat([0, 1], [3, 7]))
    np.testing.assert_array_equal(out, np.repeat([1, 0], [3, 7]))


def test_features_born_since_the_last_segmentation_vote_for_the_id_they_were_published_with():
    # Enter-leave images 185: the last segmentation held 3 tracks of an entering box under id 2,
    # with 7 of the staying box's; 13 more of the box's were born since and published under id
    # 2 frame by frame. The next segmentation holds the box's 16 tracks alone, and gives the 7
    # back to the staying box: 3 remembered are below a fifth of 16.
    def first():
        assoc = ObjectAssociator(min_overlap=3, min_overlap_fraction=0.2)
        assoc.update(np.arange(50), np.repeat([0, 1, 2, 2], [30, 10, 7, 3]))
        return assoc
    ids = np.concatenate([np.arange(50), np.arange(100, 113)])
    labels = np.repeat([0, 1, 0, 2, 2], [30, 10, 7, 3, 13])
    out = first().update(ids, labels)
    np.testing.assert_array_equal(out[-16:], np.full(16, 3))      # without them: a new id
    published = np.concatenate([np.full(50, -1), np.full(13, 2)])
    out = first().update(ids, labels, published)
    np.testing.assert_array_equal(out, np.repeat([0, 1, 0, 2], [30, 10, 7, 16]))
    # A feature's published id does not outvote its own remembered segmentations.
    out = first().update(np.arange(50), np.repeat([0, 1, 2, 2], [30, 10, 7, 3]), np.full(50, 1))
    np.testing.assert_array_equal(out, np.repeat([0, 1, 2, 2], [30, 10, 7, 3]))
