"""The constant-angular-velocity filter on published rotations, and the information it weighs by."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.core.pose_tracking import RotationChains
from ms_ros.core.replay_scoring import rotation_angle_deg
from ms_ros.core.rotation_filter import RotationFilter, rotation_information

FRAME_NS = 33_333_333


def turning(n, rate=(0.3, -0.2, 0.25), seed=0):
    """Rotations at a constant rate (rad/s) at 30 Hz, from a random start."""
    R0 = Rotation.random(random_state=seed).as_matrix()
    t = np.arange(n)[:, None] / 30.0
    return Rotation.from_rotvec(np.asarray(rate) * t).as_matrix() @ R0


def errors_deg(A, B):
    return rotation_angle_deg(np.swapaxes(A, -1, -2) @ B)


def test_a_fronto_parallel_face_tells_its_turn_in_the_image_plane_only():
    rng = np.random.default_rng(0)
    face = np.vstack([rng.uniform(-50, 50, (2, 40)), np.zeros((1, 40))])
    info = rotation_information(face, scale=1.0, sigma=0.5)
    assert info[2, 2] > 1e3
    assert abs(info[0, 0]) < 1e-9 and abs(info[1, 1]) < 1e-9
    box = rng.uniform(-50, 50, (3, 40))
    assert np.linalg.eigvalsh(rotation_information(box, scale=1.0, sigma=0.5)).min() > 1e3


def test_the_unknown_scale_takes_the_tilt_of_a_tilted_face_under_weak_perspective():
    # A face tilted about x foreshortens in v, which a scale change partly explains too: the
    # weak-perspective information about that tilt is lower than the orthographic one.
    rng = np.random.default_rng(1)
    face = Rotation.from_rotvec([0.5, 0.0, 0.0]).as_matrix() @ np.vstack(
        [rng.uniform(-50, 50, (2, 40)), np.zeros((1, 40))])
    weak = rotation_information(face, scale=1.0, sigma=0.5)
    ortho = rotation_information(face, scale=1.0, sigma=0.5, fixed_scale=True)
    assert weak[0, 0] < 0.9 * ortho[0, 0]
    assert np.all(np.linalg.eigvalsh(ortho - weak) > -1e-6)


def test_a_poorly_fixed_direction_follows_the_motion_so_far_and_a_well_fixed_one_the_measurement():
    n = 90
    R_true = turning(n)
    rng = np.random.default_rng(2)
    # Measurements good to 0.05 deg about y and z but 3 deg about x (a face's tilt).
    std = np.deg2rad([3.0, 0.05, 0.05])
    info = np.diag(1.0 / std ** 2)
    noise = Rotation.from_rotvec(rng.normal(size=(n, 3)) * std).as_matrix()
    R_meas = noise @ R_true
    filt = RotationFilter(accel_std=0.3)
    R_out = np.stack([filt.step(7, (f + 1) * FRAME_NS, R_meas[f], info) for f in range(n)])
    raw, out = errors_deg(R_meas[30:], R_true[30:]), errors_deg(R_out[30:], R_true[30:])
    assert np.median(out) < 0.5 * np.median(raw)
    # About the well-fixed axes the output stays on the measurement.
    about_yz = np.abs(Rotation.from_matrix(R_out @ np.swapaxes(R_meas, -1, -2)).as_rotvec()[30:, 1:])
    assert np.rad2deg(about_yz).max() < 0.2


def test_one_wild_measurement_is_down_weighted_and_a_new_object_starts_at_its_measurement():
    n = 40
    R_true = turning(n, seed=3)
    info = np.eye(3) / np.deg2rad(0.2) ** 2
    filt = RotationFilter()
    out = []
    for f in range(n):
        R = R_true[f] if f != 25 else Rotation.from_rotvec([0.0, 0.26, 0.0]).as_matrix() @ R_true[f]
        out.append(filt.step(1, (f + 1) * FRAME_NS, R, info))
        if f == 0:
            np.testing.assert_allclose(out[0], R_true[0], atol=1e-12)
    err = errors_deg(np.stack(out), R_true)
    assert err[25] < 2.0            # the 15 deg jump moved the published rotation by under 2 deg
    assert err[30:].max() < 0.3     # and it is forgotten within a few frames
    filt.forget(1)
    assert 1 not in filt


def test_chains_publish_the_filtered_rotations_and_prune_forgets_their_state():
    R_true = turning(5)
    chains = RotationChains(history=30, smoother=RotationFilter())
    for f in range(5):
        chains.record(4, (f + 1) * FRAME_NS, R_true[f], np.eye(3) * 1e8)
    stamps, published = chains.published(4)
    assert stamps.tolist() == [(f + 1) * FRAME_NS for f in range(5)]
    assert errors_deg(published, R_true).max() < 0.05
    chains.prune(10 * FRAME_NS)
    assert 4 not in chains and 4 not in chains.smoother


def test_the_segmenter_refuses_a_negative_acceleration_std():
    from ms_ros.core.online import OnlineSegmenter
    from ms_ros.core.online import HIDING_ACCEL_STD
    with pytest.raises(ValueError, match='pose_accel_std must be >= 0'):
        OnlineSegmenter(pose_accel_std=-1.0)
    with pytest.raises(ValueError, match='hiding_accel_std must be >= 0'):
        OnlineSegmenter(hiding_accel_std=-1.0)
    # By default the filter serves hiding objects only; pose_accel_std puts every object through it.
    default = OnlineSegmenter()
    assert default.pose_chains.smoother.accel_std == HIDING_ACCEL_STD and not default._smooth_all
    assert OnlineSegmenter(hiding_accel_std=0.0).pose_chains.smoother is None
    every = OnlineSegmenter(pose_accel_std=2.0)
    assert every.pose_chains.smoother.accel_std == 2.0 and every._smooth_all


def test_a_rotation_recorded_unsmoothed_is_published_as_measured_and_still_feeds_the_filter():
    n = 12
    R_true = turning(n, seed=6)
    noise = Rotation.from_rotvec(np.deg2rad(2.0) * np.random.default_rng(0).normal(size=(n, 3))).as_matrix()
    measured = noise @ R_true
    info = np.eye(3) / np.deg2rad(2.0) ** 2
    chains = RotationChains(history=30, smoother=RotationFilter(accel_std=0.1))
    out = [chains.record(1, (f + 1) * FRAME_NS, measured[f], info, smooth=False) for f in range(n)]
    assert np.allclose(np.stack(out), measured)                       # published as measured
    # ... and the filter has followed them: its prediction of the next frame is the smoothed one.
    predicted = chains.smoother.predict(1, (n + 1) * FRAME_NS)
    assert errors_deg(predicted[None], turning(n + 1, seed=6)[-1:])[0] < 2.0
    assert chains.record(1, (n + 2) * FRAME_NS, measured[-1], info, smooth=True) is not None


def test_a_lasting_turn_the_motion_model_did_not_predict_is_taken_after_three_outliers_in_a_row():
    n = 40
    R_true = turning(n, seed=4)
    step = Rotation.from_rotvec([0.0, 0.0, 1.0]).as_matrix()
    info = np.eye(3) / np.deg2rad(0.05) ** 2
    filt = RotationFilter(reset_after=3)
    out = np.stack([filt.step(2, (f + 1) * FRAME_NS, R_true[f] if f < 20 else step @ R_true[f], info)
                    for f in range(n)])
    target = np.concatenate([R_true[:20], step @ R_true[20:]])
    err = errors_deg(out, target)
    assert err[20] > 10.0 and err[21] > 10.0       # refused twice ...
    assert err[22:].max() < 0.5                    # ... then started again from the measurement


def test_the_node_parameter_and_the_config_files_reach_the_filter():
    import pathlib

    import yaml

    from ms_ros.nodes.segmentation_node import PARAMS, make_online_segmenter
    from ms_ros.core.online import HIDING_ACCEL_STD
    # The OnlineSegmenter itself, in this process (segmenter_worker process would hold it in a child).
    values = {**{p.name: p.default for p in PARAMS}, 'segmenter_worker': 'thread'}
    assert values['pose_accel_std'] == 0.0 and values['hiding_accel_std'] == HIDING_ACCEL_STD
    seg = make_online_segmenter(values)
    assert seg.pose_chains.smoother.accel_std == HIDING_ACCEL_STD and not seg._smooth_all
    values['hiding_accel_std'] = 0.0
    assert make_online_segmenter(values).pose_chains.smoother is None
    values['pose_accel_std'] = 2.5
    assert make_online_segmenter(values).pose_chains.smoother.accel_std == 2.5
    root = pathlib.Path(__file__).resolve().parents[1] / 'config'
    for name in ('segmentation_node.yaml', 'pipeline.yaml'):
        text = yaml.safe_load((root / name).read_text())
        for key, default in (('pose_accel_std', 0.0), ('hiding_accel_std', HIDING_ACCEL_STD)):
            found = [v['ros__parameters'][key] for v in text.values() if key in v.get('ros__parameters', {})]
            assert found == [default], (name, key, found)


def test_a_frame_without_a_measurement_turns_on_at_the_filtered_rate():
    n = 40
    R_true = turning(n, seed=5)
    info = np.eye(3) / np.deg2rad(0.1) ** 2
    filt = RotationFilter(accel_std=0.1)
    assert filt.predict(2, FRAME_NS) is None                 # nothing known of object 2 yet
    for f in range(30):
        filt.step(2, (f + 1) * FRAME_NS, R_true[f], info)
    predicted = np.stack([filt.predict(2, (f + 1) * FRAME_NS) for f in range(30, 36)])
    held = np.repeat(R_true[29][None], 6, axis=0)
    assert errors_deg(predicted, R_true[30:36]).max() < 0.3 * errors_deg(held, R_true[30:36]).max()
    assert filt.predict(2, 36 * FRAME_NS) is None            # not before the state's own stamp
