"""KLTTracker on synthetic translating texture: accuracy against known motion, id hygiene."""
import cv2
import numpy as np
import pytest

from msg_conversions.clouds import FEATURE_DTYPE
from ms_ros.tracking.klt import KLTTracker


def _texture(seed, shape=(240, 320)):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random(shape).astype(np.float32) * 255, (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)


def _shifted(tex, dx, dy):
    """tex translated by (dx, dy) pixels, sub-pixel, bilinear."""
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(tex, m, (tex.shape[1], tex.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT).astype(np.uint8)


def test_tracks_translation_within_half_a_pixel():
    tex = _texture(1)
    velocity = np.array([1.3, -0.7])
    tracker = KLTTracker(max_features=200)
    first = {}
    errors = []
    for k in range(15):
        feats = tracker.step(_shifted(tex, *(velocity * k)))
        assert feats.dtype == FEATURE_DTYPE
        for f in feats:
            first.setdefault(int(f['id']), (k, np.array([f['u'], f['v']])))
        if k == 0:
            assert feats.size >= 150
            continue
        born = np.array([first[int(i)][0] for i in feats['id']])
        start = np.array([first[int(i)][1] for i in feats['id']])
        truth = start + (k - born)[:, None] * velocity
        err = np.linalg.norm(np.stack([feats['u'], feats['v']], 1) - truth, axis=1)
        errors.append(np.median(err[born < k]))
    assert np.max(errors) < 0.5, errors
    # Most tracks survive pure translation; the survivors' sigma is small but floored.
    assert feats.size >= 150
    assert np.all(feats['sigma'] >= tracker.sigma_floor)
    assert np.median(feats['sigma']) < 1.0


def test_ids_are_never_reused_and_tracks_are_dropped_on_scene_change():
    tracker = KLTTracker(max_features=100)
    seen_alive = set()
    dead = set()
    prev = set()
    max_id = -1
    # Three unrelated textures: every cut kills the tracks, re-detection gives new ids.
    frames = [_shifted(_texture(s), k * 0.5, 0) for s in (2, 3, 4) for k in range(4)]
    frames.append(_texture(5, shape=(120, 160)).astype(np.uint8))  # size change resets
    for img in frames:
        ids = set(int(i) for i in tracker.step(img)['id'])
        assert len(ids) > 0
        dead |= prev - ids
        assert not (ids & dead), 'an id came back after its track died'
        new = ids - seen_alive
        if new:
            assert min(new) > max_id
            max_id = max(new)
        seen_alive |= ids
        prev = ids
    assert len(dead) >= 200  # the cuts really dropped the old tracks


def test_forward_backward_check_drops_occluded_tracks():
    tex = _texture(6)
    tracker = KLTTracker(max_features=150, min_features=1)
    n0 = tracker.step(_shifted(tex, 0, 0)).size
    occluded = _shifted(tex, 1, 0)
    occluded[:, :160] = 128  # a flat wall over the left half: those corners cannot be tracked
    feats = tracker.step(occluded)
    assert feats.size < 0.75 * n0
    assert np.all(feats['u'] > 150)


def test_rejects_non_gray8():
    with pytest.raises(ValueError, match='uint8'):
        KLTTracker().step(np.zeros((10, 10, 3), np.uint8))
