"""OnlineSegmenter frame by frame on synthetic feature scenes (no DDS): accuracy, id switches, model order."""
import numpy as np
import pytest
import threadpoolctl

from ms_ros.core.metrics import misclassification
from ms_ros.core import online
from ms_ros.core.online import OnlineSegmenter
from ms_ros.core.replay_scoring import POSE_LAG, ReplayFrame, score_replay
from ms_ros.synth.frames import feature_frames, klt_frames
from ms_ros.synth.scenes import build_scene

# Multithreaded BLAS on small matrices is ten times slower on a busy machine.
threadpoolctl.threadpool_limits(1)

FRAMES = 60


def replay(name, seed, frames=FRAMES, size=(320, 240), poses=False, **params):
    """Scores (score_replay) of the ideal tracker's features of a scene fed through OnlineSegmenter.

    The features are those of `ms-synth NAME --features --width W --height H` (same rng);
    poses: the segmenter computes them, at the scene's camera model, and they are scored.
    """
    scene = build_scene(name, seed=seed, width=size[0], height=size[1])
    return _segment_frames(scene, feature_frames(scene, frames), poses,
                           lambda k: (k + 1) * 33_333_333, **params)


def _segment_frames(scene, frames, poses, stamp_of, segmenter=None, pose_lag=POSE_LAG, behind=None, **params):
    """(score_replay, segmenter) of OnlineSegmenter fed `frames` of `scene`; frame k stamped
    stamp_of(k); poses: computed at the scene's camera model and scored over pose_lag frames.
    segmenter: a callable of the keyword arguments making the segmenter (closed after the
    frames), None for OnlineSegmenter with fits in line. behind(k): frame k comes with more
    waiting (OnlineSegmenter.process behind=True)."""
    if poses:
        params.setdefault('camera_model', scene.camera.model)
    if segmenter is None:
        seg = OnlineSegmenter(background='off', compute_poses=poses, **params)
    else:
        seg = segmenter(compute_poses=poses, **params)
    out = []
    try:
        for k, (ids, u, v, sigma, labels) in enumerate(frames):
            stamp = stamp_of(k)
            res = seg.process(ids, u, v, sigma, stamp=stamp, behind=bool(behind and behind(k)))
            if res is not None:
                truth = dict(zip(ids.tolist(), labels.tolist()))
                est = dict(zip(res.object_ids.tolist(), res.rotations)) if poses else {}
                out.append(ReplayFrame(stamp, res.labels, np.array([truth[i] for i in res.ids.tolist()]),
                                       est, scene.poses(k)[0] if poses else None))
    finally:
        if segmenter is not None:
            seg.close()
    return score_replay(out, pose_lag=pose_lag), seg


@pytest.mark.parametrize('name, seed', [('three-bodies', 3), ('enter-leave', 5)])
def test_three_objects_found_and_kept(name, seed):
    # The batch fit alone often settles on two objects here (its residual test is dominated
    # by noise in short windows); the online model order must find the third and keep it.
    scores, seg = replay(name, seed)
    assert scores['misclassification'] <= 0.05, scores['misclassification']
    assert scores['id_switches'] <= 1
    # (Counted in the labels: a leaving box's last few tracks are held, outside the fit's order.)
    assert np.unique(seg._last_labels[seg._last_labels >= 0]).size == 3


def test_two_bodies_not_split():
    scores, seg = replay('two-bodies', 4)
    assert scores['misclassification'] <= 0.03, scores['misclassification']
    assert scores['id_switches'] == 0
    assert seg.model_order == 2


def test_given_n_bypasses_order_logic():
    scores, seg = replay('three-bodies', 3, frames=30, n_objects=3)
    assert seg.model_order is None
    assert scores['misclassification'] <= 0.05


def test_perspective_body_is_not_split_into_two_objects():
    # Close to a pinhole camera one box gains from a split as a new object would; it gains no
    # more than splitting the other box does, so the online order stays at two (issue #6).
    # At the perspective camera's span (coverage 0.8): the affine model's longer default span
    # shows more of its misfit. Close-ups want camera_model 'perspective' in any case: with
    # the affine model seeds 1-8 measured 2-21 % wrong at 0.8 and 4-22 % at 0.7.
    scores, seg = replay('perspective-closeup', 7, frames=90, size=(640, 480), coverage=0.8)
    assert scores['misclassification'] <= 0.10, scores['misclassification']
    assert scores['id_switches'] <= 2
    assert seg.model_order == 2
    # Without that comparison the split is adopted early and kept.
    scores, seg = replay('perspective-closeup', 7, frames=90, size=(640, 480), coverage=0.8,
                         order_split_ratio=0.0)
    assert scores['misclassification'] >= 0.15
    assert seg.model_order == 3


def test_a_perspective_camera_segments_close_ups_in_four_dimensional_subspaces():
    # Under strong perspective each box's trajectories leave its 3-D affine subspace along about
    # one more direction (its depth variation); camera_model 'perspective' segments in 4-D affine
    # subspaces. Measured over 82 label frames, seeds 1-8: 1.1-21 % misclassified (five seeds
    # over 3 %) with the affine model's 3-D subspaces, 0.4-2.4 % with 4-D ones; seed 1 here.
    affine, _ = replay('perspective-closeup', 1, frames=90, size=(640, 480))
    perspective, seg = replay('perspective-closeup', 1, frames=90, size=(640, 480), camera_model='perspective')
    assert perspective['misclassification'] <= 0.03, perspective['misclassification']
    assert perspective['id_switches'] == 0 and seg.model_order == 2
    assert affine['misclassification'] >= 0.10, affine['misclassification']
    # The node's choices: anything else is refused with the list.
    with pytest.raises(ValueError, match='perspective'):
        OnlineSegmenter(camera_model='pinhole')


def test_the_epipolar_check_keeps_a_near_box_whole_and_its_features_with_it():
    # Close-up seed 12: without the check a box is split into a third object over frames
    # 16-24 and 40-43 (7.8 % wrong, measured); with it, the split fails the one-body test
    # (one F explains the box, the other box's F rejects it) and the labels stay right (0.2 %).
    checked, seg = replay('perspective-closeup', 12, frames=90, size=(640, 480), camera_model='perspective')
    assert checked['misclassification'] <= 0.02, checked['misclassification']
    assert checked['id_switches'] == 0 and seg.model_order == 2
    plain, _ = replay('perspective-closeup', 12, frames=90, size=(640, 480), camera_model='perspective',
                      epipolar_check=False)
    assert plain['misclassification'] >= 0.05, plain['misclassification']


def test_a_hiding_box_keeps_the_metric_its_window_fits_showed_before(monkeypatch):
    # Occlusion features seed 85: the far box, hiding behind the near one, was posed from the
    # shape of its last window fit, whose depth came out 2.3 times too deep (bas-relief: the
    # box turns 6 deg over the window); it turned at half its rate, median 30-frame error
    # 7.3 deg (measured). Averaging each fit's metric with those before it
    # (metric_fusion) keeps the depth the earlier fits showed: 0.7 deg.
    from ms_ros.core import metric_fusion
    def far_box_median():
        scores, _ = replay('occlusion', 85, frames=90, size=(640, 480), poses=True)
        return pose_medians(scores)[0]
    assert far_box_median() <= 2.0
    monkeypatch.setattr(metric_fusion, 'old_metric', lambda *args: None)
    assert far_box_median() >= 5.0


def test_a_short_window_adds_no_object_on_its_own_in_the_first_models_grace():
    # Close-up seed 91: at frame 15 about 50 tracks were born at once (faces turning into
    # view), the fit's span fell from 15 to 8 frames, and that window split box B (gain 7.9,
    # bar 3) while the first model's count still followed each window: three objects for 13
    # frames, 4.1 % wrong and 2.6 switches per 100 frames (measured). A window shorter than
    # 0.75 of the longest span fitted in the grace is voted on as later windows are (0.5 %, no
    # switch). With fits 2 frames late (real time) the first model came from an 8-frame fit,
    # and only the longer fits of its grace (12, 14 frames) show the 8-frame one as short.
    scores, seg = replay('perspective-closeup', 91, frames=90, size=(640, 480), camera_model='perspective')
    assert scores['id_switches'] == 0 and seg.model_order == 2
    assert scores['misclassification'] <= 0.02, scores['misclassification']
    scores = replay_late('perspective-closeup', 91, 2, camera_model='perspective')
    assert scores['id_switches'] == 0, scores['id_switches']
    assert scores['misclassification'] <= 0.02, scores['misclassification']


def test_under_perspective_a_short_window_adds_no_object_in_the_grace(monkeypatch):
    # Close-up features seed 117, fits 2 frames late: the first fits saw 8-frame windows, and
    # from frame 13 they split a box (gain 3.6 against the bar of 3; no epipolar power over 8
    # frames) while the first model's count still followed each window: 7.4 % wrong and 6.7
    # switches per 100 frames (measured). Under perspective a window under 12 frames is voted on.
    scores = replay_late('perspective-closeup', 117, 2, camera_model='perspective')
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.02, scores['misclassification']
    monkeypatch.setattr(online, '_GRACE_PERSPECTIVE_SPAN', 0)
    # (Without it the split box now stays split, 18 % wrong without a switch, as a third
    # object whose cut fitted worse is judged on its refined labels: _refined_distance.)
    off = replay_late('perspective-closeup', 117, 2, camera_model='perspective')
    assert off['id_switches'] >= 1 or off['misclassification'] >= 0.05, off['misclassification']


def test_a_near_box_the_two_object_cut_splits_is_made_whole_from_the_three_object_cut():
    # Close-up seed 86: the boxes move so alike that the affine fit's two-object cut gave a
    # fifth of box A to box B, and its three-object cut (B whole, A in two) won the model
    # order over frames 14-46: 10.9 % wrong, 1.3 switches per 100 frames (measured). The pair
    # of that cut one F explains, merged, is the two-object cut now (_one_body_merge).
    scores, seg = replay('perspective-closeup', 86, frames=90, size=(640, 480), camera_model='perspective')
    assert scores['misclassification'] <= 0.03, scores['misclassification']
    assert scores['id_switches'] == 0 and seg.model_order == 2


@pytest.mark.parametrize('seed', [1, 4])
def test_features_redetected_on_a_lost_track_keep_its_object_in_transparent_clouds(seed):
    # The three clouds overlap in the image, so a new feature's image neighbours say little
    # about its object; the tracker drops 1 % of tracks per frame and re-acquires their points
    # under new ids. A new feature where a lost track would be takes that track's label as a
    # prior (ms_ros.core.reacquisition). Measured: 0.6 % / 1.4 % wrong, 1.7 % / 2.5 % without.
    with_memory, _ = replay('transparent', seed, frames=90, size=(640, 480))
    without, _ = replay('transparent', seed, frames=90, size=(640, 480), reacquire_radius=0)
    assert with_memory['misclassification'] <= 0.02, with_memory['misclassification']
    assert with_memory['misclassification'] < without['misclassification'] - 0.007, (
        with_memory['misclassification'], without['misclassification'])


def test_a_far_box_coming_back_from_behind_keeps_its_id(monkeypatch):
    # Occlusion seed 23: the far box's tracks after it comes back are all new; they form a new
    # object in the fit, which moves with the far box's last tracks where it was (_rejoin_hidden).
    scores, _ = replay('occlusion', 23, frames=90, size=(640, 480))
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.02, scores['misclassification']
    # Without the shared subspace, its image velocity alone brings it back (_velocity_clear);
    # without that too, moving as no other object does (_moves_unlike); without any of them
    # it gets a new id.
    monkeypatch.setattr(OnlineSegmenter, '_shares_motion', lambda self, *a, **k: False)
    scores, _ = replay('occlusion', 23, frames=90, size=(640, 480))
    assert scores['id_switches'] == 0
    monkeypatch.setattr(OnlineSegmenter, '_velocity_clear', lambda self, *a, **k: False)
    scores, _ = replay('occlusion', 23, frames=90, size=(640, 480))
    assert scores['id_switches'] == 0
    monkeypatch.setattr(OnlineSegmenter, '_moves_unlike', lambda self, *a, **k: False)
    scores, _ = replay('occlusion', 23, frames=90, size=(640, 480))
    assert scores['id_switches'] >= 1                        # measured: 1, the far box's new id


def test_a_far_box_partly_hidden_is_not_merged_with_the_near_one_by_a_short_window(monkeypatch):
    # Occlusion seed 18, frame 62: over 8 frames of slow motions a cut 43 % wrong fits 2 %
    # better than the last labelling (silhouette 0.52 against 0.98); the warm start wins
    # within WARM_DISTANCE_SLACK.
    from ms_ros.core import sim
    scores, _ = replay('occlusion', 18, frames=70, size=(640, 480))
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.02, scores['misclassification']
    monkeypatch.setattr(sim, 'WARM_DISTANCE_SLACK', 1.0)
    scores, _ = replay('occlusion', 18, frames=70, size=(640, 480))
    assert scores['id_switches'] >= 2                        # measured: 4


def test_a_leaving_box_posed_from_its_shape_turns_as_smoothly_as_it_did_in_view(monkeypatch):
    # Enter-leave seed 17: the leaving box's last 20 frames are posed from its kept shape by
    # 23 -> 7 points of one face, which jump 1-3 deg a frame on their own. The smoothness
    # prior of the adjustment takes its std from how the box turned while in view
    # (acceleration level 3e-4 rad/frame^2): measured median 1.5 deg, 3.1 with the fixed
    # 0.01 it had before (2.96 and 5.4 before the kept shape carried the metric of the fits
    # before it, metric_fusion).
    def leaving_median():
        scores, _ = replay('enter-leave', 17, frames=90, size=(640, 480), poses=True)
        per_object = pose_medians(scores)
        return per_object[2]
    assert leaving_median() <= 2.0
    monkeypatch.setattr(online, '_KEPT_ACCEL_MIN', online._KEPT_ACCEL_MAX)
    assert leaving_median() > 2.5


# The tracker without its affine retirement (session 19's): the tracks some cases below were
# found on.
UNRETIRED_TRACKS = {'affine_retire': 0.0}


def replay_images(name, seed, frames=90, poses=False, tracker=None, **params):
    """score_replay of a scene's rendered images through the KLT tracker and OnlineSegmenter in
    line (the pipeline of `ms-replay` on an image bag, without DDS), truth from the id mask;
    poses: computed at the scene's camera model, 30 Hz stamps, and scored; tracker: KLTTracker
    keyword arguments."""
    scene = build_scene(name, seed=seed)
    return _segment_frames(scene, klt_frames(scene, frames, **(tracker or {})), poses,
                           (lambda k: (k + 1) * 33_333_333) if poses else (lambda k: k + 1), **params)


def test_objects_apart_are_not_merged_on_a_short_common_history(monkeypatch):
    # Enter-leave images, seed 2: the entering and the leaving box translate alike in the image;
    # over their first 17 common frames their KLT tracks share one 3-D affine subspace within
    # 0.1-0.2 noise, and short windows find no gain in keeping them apart. They stay apart until
    # the pose history shows them one body over a window's span (_merge_unproven): measured
    # 1.2 % wrong and no switch, 4.3 % and 2 switches when the fits had their way. On the
    # tracks of the tracker without its affine retirement (session 19's), which make the case.
    scores, _ = replay_images('enter-leave', 2, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.02, scores['misclassification']
    monkeypatch.setattr(OnlineSegmenter, '_merge_unproven', lambda self, *a: False)
    scores, _ = replay_images('enter-leave', 2, tracker=UNRETIRED_TRACKS)
    # Their tracks lie far apart in the image, which alone keeps them apart now (_APART_GAP).
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.02, scores['misclassification']
    # So does the span the fit takes for the tracks the leaving box holds far off its own,
    # the entering box's (_OFF_CORE_FRAMES): without both, 4.6 % and 2 switches.
    monkeypatch.setattr(online, '_APART_GAP', np.inf)
    scores, _ = replay_images('enter-leave', 2, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.03, scores['misclassification']
    monkeypatch.setattr(online, '_OFF_CORE_FRAMES', 10 ** 9)
    scores, _ = replay_images('enter-leave', 2, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] >= 1 and scores['misclassification'] >= 0.03


def test_an_over_split_the_fit_keeps_by_warm_start_is_not_taken_for_evidence(monkeypatch):
    # Enter-leave images, seed 17: the first fits split two boxes in two; warm-started from
    # that, the batch fit kept four groups for 13 frames although the fourth gained no
    # residual (-11 to +1), and its own count overrode the window order's three
    # (_fit_count_counts). Measured: 1.0 % and no switch; 1.4 % and 1 switch without it
    # (4.9 % and 2 switches before outliers were also found by their leverage).
    scores, _ = replay_images('enter-leave', 17)
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.02, scores['misclassification']
    fixed = scores['misclassification']
    monkeypatch.setattr(OnlineSegmenter, '_fit_count_counts',
                        lambda self, n_fit, k_w, raw, allow_one:
                        k_w > 1 or not allow_one or raw.get(1, np.inf) >= self.order_gain)
    scores, _ = replay_images('enter-leave', 17)
    assert scores['id_switches'] >= 1 and scores['misclassification'] > fixed


def test_a_split_of_the_box_still_in_view_is_not_taken_for_the_one_that_left(monkeypatch):
    # Enter-leave images, seed 20: after the leaving box left, the staying one split in two on
    # gains at the bar (3.0-3.2), and the split passed at once as the leaving box back (no
    # persistence asked of an object coming back). Its groups are made of old tracks; what
    # comes back is tracked anew (_returning). Measured 0.31 % and no switch; 2.37 % and 2
    # switches before. On the tracks of the tracker without its affine retirement (session
    # 19's), where the staying box splits: with it, it does not (0.35 %, no switch).
    scores, _ = replay_images('enter-leave', 20, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] == 0 and scores['misclassification'] <= 0.015, scores['misclassification']
    # The split's gain was carried by a track or two (_carrying_members, session 34): without
    # the rejoin of an object gone in this very fit (_rejoin_hidden) and with every object
    # taken for one coming back, no switch either.
    monkeypatch.setattr(OnlineSegmenter, '_rejoin_hidden', lambda self, ids_sel, fitted_obj, *a: fitted_obj)
    monkeypatch.setattr(OnlineSegmenter, '_returning', lambda self, feature_ids, labels: True)
    scores, _ = replay_images('enter-leave', 20, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] == 0
    # Where the box does split (those tracks kept in the gain), _returning alone keeps the split
    # from passing as the leaving box back.
    monkeypatch.setattr(online, '_carrying_members', lambda W, coarse, *a: np.zeros(coarse.size, bool))
    scores, _ = replay_images('enter-leave', 20, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] >= 1
    monkeypatch.undo()
    monkeypatch.setattr(OnlineSegmenter, '_rejoin_hidden', lambda self, ids_sel, fitted_obj, *a: fitted_obj)
    monkeypatch.setattr(online, '_carrying_members', lambda W, coarse, *a: np.zeros(coarse.size, bool))
    scores, _ = replay_images('enter-leave', 20, tracker=UNRETIRED_TRACKS)
    assert scores['id_switches'] == 0


def test_a_leaving_box_does_not_take_the_jumps_of_fits_weaker_than_its_kept_shape(monkeypatch):
    # Enter-leave feature tracks, seed 27: while the leaving box goes out of view its kept shape
    # fails to pose most frames, and fits of its last tracks, judged weaker than that shape,
    # stood and turned it by 9-11 deg in a frame (_asks_jump). With the pose filter of hiding
    # objects off, which smooths such jumps over (the image case this test had, seed 26, no
    # longer takes any). Measured: median 11.6 deg (its shape, from 14 frames, turns it too
    # fast: it still fails); 21.7 with short fits alone checked. That shape took in tracks of
    # another box, which the segmentation gave back later: it is now dropped (_foreign_share;
    # median 3.3 deg with the filter, 23 without it, the jump check alike), and later fits of
    # fewer tracks that show more depth replace it (_STRONGER_DEPTH); both held here, so that
    # the jump check still meets the weaker fits it is for.
    monkeypatch.setattr(online, '_FOREIGN_SHARE', np.inf)
    monkeypatch.setattr(online, '_STRONGER_DEPTH', np.inf)

    def leaving_median():
        scores, _ = replay('enter-leave', 27, frames=90, size=(640, 480), poses=True, hiding_accel_std=0.0)
        return pose_medians(scores)[2]
    assert leaving_median() <= 14.0
    monkeypatch.setattr(OnlineSegmenter, '_asks_jump',
                        lambda self, obj, span, weaker, model=None: self._hiding(obj) and span <= 10)
    assert leaving_median() > 18.0


def test_a_hiding_box_does_not_take_the_jump_of_a_fit_shorter_than_its_shapes(monkeypatch):
    # Occlusion feature tracks, seed 3: as the near box covers the far one, the fit of the far
    # box's 33 tracks left over 37 frames (its shape came from 58) turned it 8.9 deg in a frame
    # where it turns 0.3, and the 30-frame error stayed near 8 deg for the next ten frames
    # (_asks_jump). Measured without the pose filter (which also carries it, to 1.2 deg): median
    # 2.5 deg; 5.2 when only short and weaker fits were checked.
    def far_median():
        scores, _ = replay('occlusion', 3, frames=90, size=(640, 480), poses=True, hiding_accel_std=0.0)
        return pose_medians(scores)[0]
    assert far_median() <= 3.0
    monkeypatch.setattr(OnlineSegmenter, '_asks_jump',
                        lambda self, obj, span, weaker, model=None: self._hiding(obj) and (span <= 10 or weaker))
    assert far_median() > 4.0


def _no_extension(self, *args):
    """OnlineSegmenter._pose_from_extension switched off: a kept shape with too few of its
    own points in view gives no pose."""
    return None


def test_a_hiding_box_is_posed_through_the_pose_filter(monkeypatch):
    # Occlusion feature tracks, seed 18: while the near box covers the far one, the fits of its
    # few tracks left misled its pose frame to frame; the pose filter, published for hiding
    # objects only (hiding_accel_std), carries it. Measured: median 3.2 deg (2.8 before the
    # hiding box's fits carried the metric of those before them, metric_fusion); 5.3 without.
    def far_median(**params):
        scores, _ = replay('occlusion', 18, frames=90, size=(640, 480), poses=True, **params)
        return pose_medians(scores)[0]
    assert far_median() <= 3.5
    # (Without the filter its kept shape, once few of its own points are left, is now posed
    # through its newer tracks (_pose_from_extension): 1.8. Without either, as before.)
    monkeypatch.setattr(OnlineSegmenter, '_pose_from_extension', _no_extension)
    assert far_median(hiding_accel_std=0.0) > 4.5


def replay_late(name, seed, lag, poses=False, frames=90, pose_lag=POSE_LAG, behind=None, **params):
    """Scores (score_replay) of a scene's feature tracks (full size) through _LateFits(lag);
    behind: as for _segment_frames."""
    scene = build_scene(name, seed=seed)
    return _segment_frames(scene, feature_frames(scene, frames), poses, lambda k: (k + 1) * 33_333_333,
                           segmenter=lambda **p: _LateFits(lag, **p), pose_lag=pose_lag, behind=behind,
                           **params)[0]


def replay_images_late(name, seed, lag, poses=False, frames=90):
    """Scores of a scene's image pipeline (rendered, KLT-tracked) through _LateFits(lag)."""
    scene = build_scene(name, seed=seed)
    return _segment_frames(scene, klt_frames(scene, frames), poses, lambda k: (k + 1) * 33_333_333,
                           segmenter=lambda **p: _LateFits(lag, **p))[0]


def pose_medians(scores):
    """{true object: median pose error, deg} of score_replay's scores."""
    return {o['true']: o['median'] for o in scores['pose_error_deg']['per_object']}


class _LateFits(OnlineSegmenter):
    """Background fits adopted exactly `lag` frames after the frame whose window they saw, as
    in real time on two cores (bench/offline_scenes.py --fit-lag), whatever they took."""

    def __init__(self, lag, **params):
        super().__init__(background='thread', **params)
        self.lag = lag

    def _collect(self, wait=False):
        if self._pending is None or self._frames - self._pending[1][5] < self.lag:
            return False
        return super()._collect(wait=True)


def test_an_entering_and_a_leaving_box_that_drift_alike_are_two_objects(monkeypatch):
    # Enter-leave feature tracks seed 104, fits 3 frames late: the entering and the leaving box
    # drift the same way, and their split gained 2.0-3.3 over the windows of frames 12-46
    # against the bar of 3 (and over some of them was taken for model mismatch): one object
    # for 30 frames, 9.4 % wrong and a switch (measured). Their halves lie 50-70 neighbour
    # spacings apart in the image, which no split of one body does: 0.9 %, no switch.
    scores = replay_late('enter-leave', 104, 3)
    assert scores['id_switches'] == 0, scores['id_switches']
    assert scores['misclassification'] <= 0.02, scores['misclassification']
    monkeypatch.setattr(online, '_APART_GAP', np.inf)
    assert replay_late('enter-leave', 104, 3)['misclassification'] >= 0.05


def test_a_cached_shape_whose_tracks_went_to_another_object_is_dropped(monkeypatch):
    # Transparent feature tracks seed 123, fits 3 frames late: the first fit gave the plane 10
    # tracks of the clouds (43 for its 33). Its shape came out general, its depth information
    # inflated by their lever arm, and when the next fits gave those tracks back the plane
    # seemed to be hiding (a fifth of its tracks gone): that shape posed it for 75 frames,
    # 6-10 deg off (median 14.5 deg, measured). A shape a tenth of whose tracks in view another
    # object holds is dropped.
    assert pose_medians(replay_late('transparent', 123, 3, poses=True))[0] <= 3.0
    monkeypatch.setattr(online, '_FOREIGN_SHARE', np.inf)
    assert pose_medians(replay_late('transparent', 123, 3, poses=True))[0] >= 8.0


def test_the_transparent_plane_is_posed_over_the_pose_history_with_the_tracks_it_had(monkeypatch):
    # Transparent images seed 203, fits 3 frames late: the plane turns little out of its own
    # plane, and its window fits (even over 40-70 frames, of the tracks alive now) landed at
    # different members of the family of shapes its constraints leave open, 4-17 deg off over
    # 30 frames (median 5.5 deg, measured). Its KLT tracks live 20-40 frames; over the 90
    # frames of the pose history, with every track it had there, its shape is fixed (0.3 deg).
    assert pose_medians(replay_images_late('transparent', 203, 3, poses=True))[0] <= 1.5
    monkeypatch.setattr(OnlineSegmenter, '_plane_over_history', lambda self, *a: None)
    assert pose_medians(replay_images_late('transparent', 203, 3, poses=True))[0] >= 4.0


def test_the_fitted_span_takes_in_the_tracks_an_object_holds_far_off_its_own(monkeypatch):
    # Enter-leave images seed 213, fits 3 frames late: the entering and the leaving box drift
    # alike, and the first fit gave the entering box's 7 tracks at the left border to the
    # leaving box at the right. Its new tracks there took the leaving box's label too, and the
    # fitted span, kept long enough for most of the leaving box's tracks (as its label's
    # share), left them out: one object for 30 frames, 6.3 % wrong and a switch (measured).
    # The tracks an object holds far off its spatial core count as a group of their own: the
    # span shortens to take in half of them, and the fit splits them off: 2.7 %.
    scores = replay_images_late('enter-leave', 213, 3)
    assert scores['misclassification'] <= 0.03, scores['misclassification']
    assert scores['id_switches'] == 0
    monkeypatch.setattr(online, '_OFF_CORE_FRAMES', 10 ** 9)
    assert replay_images_late('enter-leave', 213, 3)['misclassification'] >= 0.05


def test_two_parts_of_a_group_far_apart_are_a_start_for_the_cut_of_one_object_more(monkeypatch):
    # Enter-leave images seed 222, fits 3 frames late: the entering box (left border) and the
    # leaving box (right border) drift alike, and from frame 17 they were one group; the cut
    # for three objects split off 5-24 tracks of either, gaining 0-1.3 over some windows
    # (bar 2 for parts far apart), and the split waited until frame 38: 6.1 % wrong and a
    # switch (measured). The group's two parts far apart in the image start that cut as well,
    # and it is taken when it fits better: the boxes split at frame 20, 1.1 %.
    scores = replay_images_late('enter-leave', 222, 3)
    assert scores['misclassification'] <= 0.02, scores['misclassification']
    assert scores['id_switches'] == 0
    monkeypatch.setattr(online, '_apart_split_start', lambda W, labels, k: None)
    assert replay_images_late('enter-leave', 222, 3)['misclassification'] >= 0.05


def test_a_box_coming_into_view_face_first_is_posed_from_its_shape_not_as_a_plane(monkeypatch):
    # Enter-leave feature tracks seed 216, fits 3 frames late: the entering box's tracks that
    # cover the fitted span are those of the face that came into view first, and its window
    # fits were planes (section 8) 13-16 deg off within their 17 frames; its 10-frame rotation
    # error over the first 40 frames, median 6.5 deg (measured). A plane's fit of a body whose
    # shape came from a general fit gives way to that shape, which takes in the new tracks: 1.4.
    def entering_box_median():
        return pose_medians(replay_late('enter-leave', 216, 3, poses=True, frames=41, pose_lag=10))[0]
    assert entering_box_median() <= 2.5
    monkeypatch.setattr(OnlineSegmenter, '_flat_view_of_body', lambda self, model, motion: False)
    assert entering_box_median() >= 5.0


def test_a_box_seen_mostly_through_one_face_is_not_taken_for_a_plane_with_a_foreign_track():
    # Three-bodies images seed 208, fits 3 frames late: from frame 55 one box showed one face
    # and its depth lay mostly in one track on the next; without that track its 30-frame
    # windows were rank 2, and they were posed as a plane with a foreign track
    # (_plane_without_foreign_tracks), at 0.10 px where the rigid fit of all its tracks
    # reprojects at 0.03: 11-20 deg off for 25 frames, median 17.8 deg (measured). The plane
    # stands only when it reprojects better than the rigid fit.
    assert pose_medians(replay_images_late('three-bodies', 208, 3, poses=True))[2] <= 1.5


def test_a_leaving_box_takes_a_fit_of_fewer_tracks_that_show_more_depth(monkeypatch):
    # Enter-leave feature tracks seed 121, fits 3 frames late: the leaving box was kept with the
    # shape of a 42-frame fit of 43 tracks (depth information 12.9e3, its true depth ratio 0.5),
    # and fits of its 33 and 31 tracks over 45 and 48 frames (18.3e3 and 24.1e3, ratios 0.8
    # and 0.9) were refused for their fewer tracks: the box turned on with that shape's error,
    # median 9.0 deg (measured). A fit that shows 1.25 times the depth is taken: 1.6 deg.
    assert pose_medians(replay_late('enter-leave', 121, 3, poses=True))[2] <= 3.0
    monkeypatch.setattr(online, '_STRONGER_DEPTH', np.inf)
    assert pose_medians(replay_late('enter-leave', 121, 3, poses=True))[2] >= 6.0


def test_a_third_object_is_judged_on_refined_labels_when_its_cut_fits_worse(monkeypatch):
    # Moving-camera feature tracks seed 132, fits 3 frames late: the background stayed joined
    # to a box for 35 frames, as the 3-object cuts of the windows at frames 20 and 26 fitted
    # worse than 2 objects did (negative gains), which broke the vote each time; refined, both
    # gain 4-6 against the bar of 3 (measured): 6.2 % wrong -> 4.4 %.
    assert replay_late('moving-camera', 132, 3)['misclassification'] <= 0.05
    monkeypatch.setattr(online, '_refined_distance', lambda candidate, k: np.inf)
    assert replay_late('moving-camera', 132, 3)['misclassification'] >= 0.055


def test_the_first_labels_wait_for_agreeing_fits_counted_in_fits_not_frames():
    # With fits 3 frames late (real time's cadence), two agreeing fits take 6 frames, and a
    # wait of 4 frames published whatever the first fits said; and the early first fit (a
    # window of min_track_frames, started so that labels are due without a fit in line) agreed
    # with the next on one object. Moving-camera feature tracks, seed 63: the first 6 label
    # frames 37-58 % wrong (one object, then two), 4.8 % over the run; now 0.8 %.
    scene = build_scene('moving-camera', seed=63)
    seg = _LateFits(3)
    try:
        scores, first = [], None
        for k, (ids, u, v, sigma, labels) in enumerate(feature_frames(scene, 40)):
            res = seg.process(ids, u, v, sigma, stamp=(k + 1) * 33_333_333)
            if res is not None:
                first = k if first is None else first
                truth = dict(zip(ids.tolist(), labels.tolist()))
                scores.append(misclassification(res.labels, np.array([truth[i] for i in res.ids.tolist()])))
    finally:
        seg.close()
    assert max(scores[:3]) <= 0.05, scores[:6]
    assert np.mean(scores) <= 0.02, np.mean(scores)
    # It waits, but for at most _FIRST_MODEL_WAIT fits (here 4 fits of 3 frames after labels are due).
    assert seg.min_frames - 1 < first <= seg.min_frames - 1 + 3 * 4, first


def test_a_leaving_box_down_to_its_last_few_tracks_keeps_its_id():
    # enter-leave features seed 69: the leaving box (object 2) moves much like the entering
    # one; down to 7-9 tracks, more than the fit can tell apart and fewer than the model order
    # counts as an object, its tracks were fitted with the rest, went with 65 of the entering
    # box into a group of a new id (an id switch, 1.3 per 100 frames) and took that box's
    # labels with them. Now they are held (OnlineSegmenter._held) until they leave.
    scene = build_scene('enter-leave', seed=69)
    scores, seg = _segment_frames(scene, feature_frames(scene, 68), False, lambda k: (k + 1) * 33_333_333)
    assert scores['id_switches'] == 0
    assert scores['misclassification'] <= 0.004, scores['misclassification']


def test_a_far_box_back_from_behind_moving_unlike_the_near_one_gets_its_id_back():
    # occlusion features seed 75: the far box is hidden down to one held track for 13 frames,
    # in which its slow drift turns round (wobble); back, it is where it was last seen whole
    # and moves as no other object, but not as it last did: it came back as a new object.
    scene = build_scene('occlusion', seed=75)
    scores, seg = _segment_frames(scene, feature_frames(scene, 86), False, lambda k: (k + 1) * 33_333_333)
    assert scores['id_switches'] == 0
    assert scores['misclassification'] <= 0.025, scores['misclassification']


def test_a_hiding_box_keeps_its_shape_when_tracks_born_on_the_occluding_edge_misfit_it():
    # Occlusion images seed 101, fits 3 frames late: the far box, half hidden, was posed from
    # its kept shape at 0.06 px rms by 42 of its points, but the frame was judged with its
    # tracks born since (some on the near box's edge, sliding along it) at 0.27 px against a
    # bound of 0.21: the shape was dropped, and fits of the one face left in view turned the
    # box 10 deg off over 20 frames (median 5.6 deg, measured). Half the points of the fit
    # the shape came from now pose the frame on their own (0.2 deg).
    scores = replay_images_late('occlusion', 101, 3, poses=True)
    per_object = pose_medians(scores)
    assert per_object[0] <= 1.5, per_object


def test_the_near_box_is_not_split_on_the_cost_of_the_hidden_box_s_last_track():
    # Occlusion images seed 193, fits 3 frames late: the far box hidden behind the near one,
    # one of its last tracks lay among the near box's 208 in the window of frame 72. Cut off
    # with 12 of them it fitted their group, and the near box split in three on a gain of 38
    # (bar 3), 56 % of it that one track's: 4.59 % wrong, 2.7 switches per 100 frames
    # (measured). With the one or two tracks that carry most of a split's gain left out of it
    # (_carrying_members): 1.81 %, none.
    scores = replay_images_late('occlusion', 193, 3)
    assert scores['id_switches'] == 0, scores['id_switches']
    assert scores['misclassification'] <= 0.025, scores['misclassification']


def test_the_near_box_is_not_split_on_what_the_hidden_box_s_last_three_tracks_bent():
    # Occlusion feature tracks seed 199, fits 3 frames late: the far box's last three tracks,
    # among the near box's 122 in the window of frame 75, bent the near box's group of the
    # poor 2-object cut; the 3-object cut that put them with 29 of its tracks gained 14.6 over
    # it (bar 3), and the near box split for the last 13 frames: 5.28 % wrong, 2.7 switches per
    # 100 (measured). Judged without the members that bent either cut (three sharing a
    # direction found too, subspace.bending_members): 1.39 %, none.
    scores = replay_late('occlusion', 199, 3)
    assert scores['id_switches'] == 0, scores['id_switches']
    assert scores['misclassification'] <= 0.025, scores['misclassification']


def test_a_leaving_box_is_posed_from_its_last_few_shape_points_before_a_fit_of_one_face(monkeypatch):
    # Enter-leave feature tracks seed 181, fits 3 frames late: at frame 52 five points of the
    # leaving box's kept shape are left among its 8 tracks in view. Posed from no fewer than 6,
    # the window fit of those 8 (one face) took over, jumped 3 deg in two frames and set the
    # pose filter's rate, at which the box turned on 1.8 deg a frame where it turns 0.6:
    # median 6.5 deg (measured). From as few as 4 shape points while it has fewer than 20
    # tracks in view: 1.5 deg.
    assert pose_medians(replay_late('enter-leave', 181, 3, poses=True))[2] <= 2.0
    monkeypatch.setattr(online, '_KEPT_POSE_POINTS', online._POSE_MEMBERS)
    # (Posed through its newer tracks once fewer than 6 shape points are left,
    # _pose_from_extension, it is 1.5 even so; without that, as it was.)
    monkeypatch.setattr(OnlineSegmenter, '_pose_from_extension', _no_extension)
    assert pose_medians(replay_late('enter-leave', 181, 3, poses=True))[2] >= 4.0


def test_a_leaving_box_is_held_though_an_entering_box_is_born_where_it_was():
    # Enter-leave feature tracks seed 184, fits 1 frame late: the entering box's new tracks lay
    # where the leaving box was last seen whole, so its last 7 tracks were not held but fitted,
    # and the fit's cut for two objects put them apart and the entering and the staying box
    # together; the entering box split off again and was taken for the leaving one. Measured
    # 1.22 % wrong and 2.6 switches per 100 frames; with new tracks already published as
    # another object's not counted as the leaving box's: 0.57 % and none.
    scores = replay_late('enter-leave', 184, 1)
    assert scores['id_switches'] == 0, scores['id_switches']
    assert scores['misclassification'] <= 0.01, scores['misclassification']


# The frames (1) the segmenter was behind the camera on in one real-time run of enter-leave
# feature tracks seed 241 (bench/replay_timing.py record): from frame 19, most of them.
_BEHIND_ENTER_LEAVE_241 = '0' * 19 + ('11101110110111111110111111110111110111111111111011010101101001010110110')


def _old_light_pose(self, obj, check, in_obj, translation):
    """OnlineSegmenter._light_pose before it let a hiding object be posed in full."""
    model = self._pose_models.get(obj)
    if model is not None and not model.kept:
        inc = self._pose_from_model(model, check, in_obj, obj)
        if inc is not None:
            return self._record_pose(obj, int(check.stamp), inc, model, check, in_obj), inc[1]
    return self.pose_chains.update(obj, self.window.stamps[-1:], None, None, None, extrapolate=True,
                                   smooth=self._smooths(obj)), translation


def test_a_segmenter_behind_the_camera_still_refits_a_box_as_it_begins_to_leave(monkeypatch):
    # Enter-leave feature tracks seed 241, fits 3 frames late, frames behind as in that run:
    # posed from their cached shapes only, the leaving box had no refit from frame 31 to 38
    # and was kept, from frame 39, with the shape of the fit of frame 30, then went astray:
    # 30-frame error 5.3 deg (the run itself: 5.3; 1.1 when no frame is behind). A hiding
    # object is posed in full even when behind: 2.8.
    behind = lambda k: _BEHIND_ENTER_LEAVE_241[k] == '1'
    assert pose_medians(replay_late('enter-leave', 241, 3, poses=True, behind=behind))[2] <= 3.3
    monkeypatch.setattr(OnlineSegmenter, '_light_pose', _old_light_pose)
    assert pose_medians(replay_late('enter-leave', 241, 3, poses=True, behind=behind))[2] >= 4.5


def test_a_hiding_box_whose_own_points_left_is_posed_through_its_newer_tracks(monkeypatch):
    # Occlusion feature tracks seed 250, fits 3 frames late: the far box's kept shape had 11,
    # 9, 8, 6, then 2 of its own points in view as it went behind the near box, and none of the
    # tracks born on its visible face had joined the shape. Posed from window fits of that one
    # face instead it drifted 11 deg in 10 frames: median 30-frame error 3.6 deg. Adjusted
    # with its newer tracks from the last published rotation (_pose_from_extension): 2.0.
    assert pose_medians(replay_late('occlusion', 250, 3, poses=True))[0] <= 2.5
    monkeypatch.setattr(OnlineSegmenter, '_pose_from_extension', _no_extension)
    assert pose_medians(replay_late('occlusion', 250, 3, poses=True))[0] >= 3.0


def test_a_leaving_box_seen_through_one_face_keeps_the_turn_it_had_in_view(monkeypatch):
    # Enter-leave feature tracks seed 248, fits 3 frames late: posed from its kept shape's last
    # 7-17 points, all on one face, the leaving box turned 0.4-0.6 deg a frame about the
    # image's vertical where it turned 0.15: 3.2 deg. With the acceleration prior of its kept
    # frames at the level it showed in view (_KEPT_ACCEL_FACTOR 1, not 2): 2.2.
    assert pose_medians(replay_late('enter-leave', 248, 3, poses=True))[2] <= 2.6
    monkeypatch.setattr(online, '_KEPT_ACCEL_FACTOR', 2.0)
    assert pose_medians(replay_late('enter-leave', 248, 3, poses=True))[2] >= 2.9
