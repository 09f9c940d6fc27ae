"""KLTTracker on synthetic translating texture: accuracy against known motion, id hygiene."""
import cv2
import numpy as np
import pytest

from msg_conversions.clouds import FEATURE_DTYPE
from ms_ros.tracking import klt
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


# -- purity: a track follows one surface point or retires ---------------------------------------

def _square(seed, n=15, contrast=110):
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 1.0)
    return cv2.normalize(tex, None, 0, contrast, cv2.NORM_MINMAX)


def _crossing_frame(k, ta, tb, shape=(100, 160)):
    """Two textured squares sliding through each other, added like transparent objects."""
    img = np.full(shape, 30.0, np.float32)
    n = ta.shape[0]
    corners = np.array([[30 + 2 * k, 40], [115 - 2 * k, 41]])
    for (x, y), tex in zip(corners, (ta, tb)):
        img[y:y + n, x:x + n] += tex
    return img.astype(np.uint8), corners.astype(float)


def _worst_offsets(tracker, frames=40):
    """{id: largest distance from the point of its square it started on} over the crossing."""
    ta, tb = _square(1), _square(2)
    born, worst = {}, {}
    for k in range(frames):
        img, corners = _crossing_frame(k, ta, tb)
        feats = tracker.step(img)
        for i, u, v in zip(feats['id'].tolist(), feats['u'], feats['v']):
            rel = np.array([u, v]) - corners
            if i not in born:
                inside = np.all((rel >= -1) & (rel <= ta.shape[0]), axis=1)
                assert inside.any(), 'a corner was found off the squares'
                # Born where the squares overlap: no single true point to follow.
                j = int(np.argmax(inside))
                born[i] = (j, rel[j]) if inside.sum() == 1 else None
            if born[i] is None:
                continue
            own, offset = born[i]
            worst[i] = max(worst.get(i, 0.0), float(np.linalg.norm(rel[own] - offset)))
    return worst


def test_crossing_spots_retire_their_ids_instead_of_swapping():
    # Without the appearance check LK follows whichever square dominates the window.
    plain = _worst_offsets(KLTTracker(max_features=40, min_features=40, ncc_threshold=0.0))
    assert max(plain.values()) > 10.0
    tracker = KLTTracker(max_features=40, min_features=40)
    worst = _worst_offsets(tracker)
    assert max(worst.values()) < 3.0, sorted(worst.values())[-5:]
    # The squares are re-detected after the crossing: more ids than squares' corners at the start.
    assert len(worst) > len(plain)


def _occlusion_run(tracker, frames=45):
    """Static texture, an opaque textured square sliding over it; returns {id: set of labels}."""
    bg = _texture(3, shape=(120, 200))
    occ = _texture(4, shape=(40, 40))
    labels = {}
    for k in range(frames):
        img, covered = bg.copy(), np.zeros(bg.shape, bool)
        x = -40 + 4 * k
        if x + 40 > 0:
            img[40:80, max(x, 0):x + 40] = occ[:, max(x, 0) - x:]
            covered[40:80, max(x, 0):x + 40] = True
        feats = tracker.step(img.astype(np.uint8))
        ui = np.clip(np.rint(feats['u']).astype(int), 0, 199)
        vi = np.clip(np.rint(feats['v']).astype(int), 0, 119)
        for i, on in zip(feats['id'].tolist(), covered[vi, ui]):
            labels.setdefault(i, set()).add(bool(on))
    return labels


def test_a_patch_that_becomes_occluded_is_dropped():
    plain = _occlusion_run(KLTTracker(max_features=200, ncc_threshold=0.0))
    assert sum(len(s) > 1 for s in plain.values()) >= 10  # the occluder drags tracks along
    labels = _occlusion_run(KLTTracker(max_features=200))
    impure = sum(len(s) > 1 for s in labels.values())
    assert impure <= 1, impure
    # Both surfaces keep being tracked: the occluder and the background.
    assert sum(s == {True} for s in labels.values()) >= 10
    assert sum(s == {False} for s in labels.values()) >= 100


def test_smooth_rotation_keeps_long_tracks():
    tex = _texture(7, shape=(240, 320))
    tracker = KLTTracker(max_features=200)
    centre = (159.5, 119.5)
    first = tracker.step(tex.astype(np.uint8))
    for k in range(1, 30):
        m = cv2.getRotationMatrix2D(centre, 0.5 * k, 1.0)
        feats = tracker.step(cv2.warpAffine(tex, m, (320, 240), flags=cv2.INTER_LINEAR,
                                            borderMode=cv2.BORDER_REFLECT).astype(np.uint8))
    # 15 degrees in 0.5 degree steps: the appearance reference follows, most tracks live on.
    assert np.isin(first['id'], feats['id']).mean() > 0.6


def test_merge_distance_drops_both_tracks_of_a_close_pair():
    tex = _texture(8)
    tracker = KLTTracker(max_features=150, min_features=1, min_distance=3.0, merge_distance=6.0)
    feats = tracker.step(tex.astype(np.uint8))
    p = np.stack([feats['u'], feats['v']], 1)
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
    close = set(feats['id'][d.min(1) < 6.0].tolist())
    assert close
    after = set(tracker.step(_shifted(tex, 0.3, 0))['id'].tolist())
    assert not (after & close)
    assert after == set(feats['id'].tolist()) - close
    assert tracker.n_merged_ == len(close)


def test_ncc_patch_can_change_between_frames():
    tex = _texture(9)
    tracker = KLTTracker(max_features=100)
    ids = tracker.step(_shifted(tex, 0, 0))['id']
    tracker.ncc_patch = 7
    again = tracker.step(_shifted(tex, 0.5, 0))['id']
    assert np.isin(ids, again).mean() > 0.9


def test_affine_patch_can_change_or_turn_off_between_frames():
    # Runtime parameter changes (tracker_node): templates are re-taken at the new size.
    tex = _texture(9)
    tracker = KLTTracker(max_features=100)
    ids = tracker.step(_shifted(tex, 0, 0))['id']
    for k, size in enumerate((11, 0, 15), start=1):
        tracker.affine_patch = size
        feats = tracker.step(_shifted(tex, 0.5 * k, 0))
        assert np.isin(ids, feats['id']).mean() > 0.9, size
    # Still on the texture point after the changes: pure translation by 1.5 px.
    start = {int(i): (u, v) for i, u, v in zip(*[tracker.step(_shifted(tex, 1.5, 0))[c] for c in ('id', 'u', 'v')])}
    feats = tracker.step(_shifted(tex, 2.0, 0))
    moved = [u - start[int(i)][0] for i, u in zip(feats['id'], feats['u']) if int(i) in start]
    assert abs(np.median(moved) - 0.5) < 0.05


def test_affine_patch_turned_off_and_on_again_retakes_its_templates():
    # While off the templates are not kept; tracks born meanwhile must not be left without one.
    tex = _texture(9)
    tracker = KLTTracker(max_features=100)
    tracker.step(_shifted(tex, 0, 0))
    tracker.affine_patch = 0
    tracker.step(_shifted(tex, 0.5, 0))
    tracker.max_features = tracker.min_features = 150
    tracker.step(_shifted(tex, 1.0, 0))
    tracker.affine_patch = 15
    assert tracker.step(_shifted(tex, 1.5, 0)).size > 100


def _passing_spots(k, sep, sigma=1.8):
    """Two Gaussian spots added onto a dark image, passing each other sep px apart (transparent scenes)."""
    yy, xx = np.mgrid[0:100, 0:160].astype(np.float32)
    img = np.full((100, 160), 18.0, np.float32)
    spots = np.array([(40 + 1.5 * k, 50.0), (120 - 1.5 * k, 50.0 + sep)])
    for (x, y), a in zip(spots, (160, 190)):
        img += a * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2))
    img += np.random.default_rng(k).normal(0, 2.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), spots


def _spot_run(tracker, sep=8.0, frames=54):
    """(ids alive from the first frame to the last, worst distance of a track from its own spot)."""
    feats = tracker.step(_passing_spots(0, sep)[0])
    own = {}
    survivors = set(feats['id'].tolist())
    worst = 0.0
    for k in range(1, frames):
        img, spots = _passing_spots(k, sep)
        feats = tracker.step(img)
        for i, u, v in zip(feats['id'].tolist(), feats['u'], feats['v']):
            d = np.linalg.norm(spots - [u, v], axis=1)
            own.setdefault(i, int(np.argmin(d)))
            worst = max(worst, float(d[own[i]]))
        survivors &= set(feats['id'].tolist())
    return survivors, worst


def test_spots_passing_close_keep_their_tracks_through_a_second_try_in_a_small_window():
    # 8 px apart, each spot enters the other's 15 px LK window and appearance patch: the big
    # window's solution is pulled off the spot and the appearance check retires both tracks.
    # (Without the affine drift correction, which on its own keeps these two centred.)
    survivors, _ = _spot_run(KLTTracker(max_features=10, min_features=2, retry_win_size=0, affine_patch=0))
    assert not survivors
    # The 7 px second try stays on each spot and passes the same check.
    survivors, worst = _spot_run(KLTTracker(max_features=10, min_features=2, affine_patch=0))
    assert len(survivors) == 2 and worst < 2.0, (survivors, worst)    # measured 1.44 px
    # The default tracker (second try and affine alignment) keeps both, on their spots.
    survivors, worst = _spot_run(KLTTracker(max_features=10, min_features=2))
    assert len(survivors) == 2 and worst < 2.0, (survivors, worst)    # measured 1.35 px


def _turning_texture_drift(**kw):
    """Median distance (pixels, in the image) from its surface point of every track 40+ frames old,
    on a texture turning 0.4 deg and growing 0.3 % per frame about the image centre."""
    tex = _texture(5).astype(np.float32)
    tracker = KLTTracker(max_features=150, **kw)
    born, errors = {}, []
    for k in range(60):
        M = cv2.getRotationMatrix2D((160.0, 120.0), 0.4 * k, 1.0 + 0.003 * k)
        img = cv2.warpAffine(tex, M, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        feats = tracker.step(img.astype(np.uint8))
        back = cv2.invertAffineTransform(M)
        for i, u, v in zip(feats['id'].tolist(), feats['u'], feats['v']):
            src = back @ [u, v, 1.0]              # the texture point the track is on now
            k0, src0 = born.setdefault(i, (k, src))
            if k - k0 >= 40:
                errors.append(np.linalg.norm(src - src0) * (1.0 + 0.003 * k))
    return float(np.median(errors))


def test_affine_alignment_to_the_first_appearance_removes_drift():
    plain = _turning_texture_drift(affine_patch=0)
    aligned = _turning_texture_drift()
    assert plain > 0.3, plain          # measured 0.53 px: LK alone drifts on a turning surface
    assert aligned < 0.1, aligned      # measured 0.014 px


def _strip_edge_drift(**tracker_args):
    """Largest error (px), against the strip's motion, of the tracks that start on a textured
    strip turning and sliding over a fainter static texture: the planar-linear rod's case,
    where windows near the long edges take in the background and LK slides along the edge."""
    background = _texture(7) * 0.5 + 60
    strip_texture = _texture(8)
    h, w = background.shape
    on_strip = np.zeros((h, w), np.uint8)
    on_strip[105:135, 40:280] = 1
    tracker = KLTTracker(max_features=300, **tracker_args)
    first, worst = {}, 0.0
    retired = 0
    for k in range(40):
        M = cv2.getRotationMatrix2D((160.0, 120.0), np.degrees(0.004 * k), 1.0)
        M[:, 2] += (0.6 * k, 0.25 * k)
        inside = cv2.warpAffine(on_strip, M, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
        image = np.where(inside, cv2.warpAffine(strip_texture, M, (w, h)), background).astype(np.uint8)
        feats = tracker.step(image)
        retired += tracker.n_retired_
        src = np.column_stack([feats['u'], feats['v'], np.ones(feats.size)]) @ cv2.invertAffineTransform(M).T
        for i, s in zip(feats['id'].tolist(), src):
            s0 = first.setdefault(i, s)
            if 106 <= s0[1] <= 134 and 41 <= s0[0] <= 279:
                worst = max(worst, float(np.linalg.norm(s - s0)))
    return worst, retired


def test_tracks_that_no_affine_warp_explains_are_retired_before_they_slide_along_an_edge():
    plain, none = _strip_edge_drift(affine_retire=0.0)
    kept, retired = _strip_edge_drift()
    assert none == 0 and retired > 0
    assert plain > 2.0, plain          # measured 2.27 px
    assert kept < 1.5, kept            # measured 1.03 px


def test_spots_on_a_flat_ground_are_spared_by_the_affine_retirement():
    rng = np.random.default_rng(3)
    spot = np.exp(-0.5 * (np.arange(15) - 7.0) ** 2 / 1.4 ** 2)
    spots = 18.0 + 150.0 * np.outer(spot, spot).ravel() + rng.normal(0, 2, (4, 225))
    textured = rng.normal(100, 30, (4, 225))
    assert np.all(klt._isolated_spots(spots)) and not np.any(klt._isolated_spots(textured))


def test_a_repeated_frame_leaves_every_track_as_it_is():
    tex = _texture(4)
    tracker = KLTTracker(max_features=200)
    for k in range(8):
        feats = tracker.step(_shifted(tex, 0.8 * k, 0.3 * k))
    again = [tracker.step(_shifted(tex, 0.8 * 7, 0.3 * 7)) for _ in range(5)]
    for f in again:
        np.testing.assert_array_equal(f, feats)
    moved = tracker.step(_shifted(tex, 0.8 * 8, 0.3 * 8))
    assert np.median(moved['u'][np.isin(moved['id'], feats['id'])]) != np.median(feats['u'])
