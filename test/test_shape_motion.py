"""Shape and motion of one rigid object (Costeira & Kanade 1998, section 2.2)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ms_ros.core.shape_motion import ObjectMotion, metric_upgrade, recover_shape_and_motion

MIRROR = np.diag([1.0, 1.0, -1.0])


def rigid_body(seed, F=30, P=40, noise=0.1, scales=None, planar=False, spin=0.8):
    """(F, P, 2) pixels of a random body rotating and translating; true R (F,3,3) and S (3,P)."""
    rng = np.random.default_rng(seed)
    S = rng.uniform(-100, 100, (3, P))
    if planar:
        S[2] = 0.0
    S -= S.mean(axis=1, keepdims=True)
    t = np.linspace(0.0, 1.0, F)
    R = (Rotation.from_rotvec(np.outer(t, rng.normal(size=3) * spin))
         * Rotation.random(random_state=seed)).as_matrix()
    s = np.ones(F) if scales is None else scales
    centre = rng.uniform(200, 400, 2) + np.outer(t, [20.0, -10.0])
    X = s[:, None, None] * np.einsum('fij,jp->fpi', R[:, :2], S) + centre[:, None, :]
    return X + rng.normal(scale=noise, size=X.shape), R, S, centre


def relative_rotation_error_deg(R_est, R_true):
    """Largest angle between R_f R_0^T and the truth, under the better of the two depth mirrors."""
    rel_true = R_true @ R_true[0].T
    errors = []
    for D in (np.eye(3), MIRROR):
        rel = D @ (R_est @ R_est[0].T) @ D
        cos = (np.trace(rel @ np.transpose(rel_true, (0, 2, 1)), axis1=1, axis2=2) - 1) / 2
        errors.append(np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
    return min(errors)


def assert_proper_rotations(R):
    np.testing.assert_allclose(R @ np.transpose(R, (0, 2, 1)), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


@pytest.mark.parametrize('seed', range(4))
def test_orthographic_rotations_shape_and_translation(seed):
    X, R, S, centre = rigid_body(seed)
    m = recover_shape_and_motion(X, sigma=0.1)
    assert isinstance(m, ObjectMotion)
    assert m.degenerate == 'general' and m.rank == 3
    assert m.rotations.shape == (30, 3, 3) and m.translations.shape == (30, 3) and m.shape.shape == (3, 40)
    assert_proper_rotations(m.rotations)
    np.testing.assert_allclose(m.rotations[0], np.eye(3), atol=1e-12)    # gauge: frame 0
    assert relative_rotation_error_deg(m.rotations, R) < 1.0
    # Metric shape: the truth in frame-0 camera axes, up to the depth mirror.
    S0 = R[0] @ S
    err = min(np.abs(D @ m.shape - S0).max() for D in (np.eye(3), MIRROR))
    assert err < 1.0                                                     # pixels, on a 200-pixel body
    assert np.sum(m.shape[2] ** 3) >= 0                                  # the documented mirror choice
    np.testing.assert_allclose(m.translations[:, :2], centre, atol=0.1)  # centroid, eq. 14
    assert m.residual < 0.15


def test_weak_perspective_scales_and_rotations():
    F = 30
    scales = 1.0 + 0.4 * np.linspace(0, 1, F)
    X, R, S, _ = rigid_body(7, F=F, scales=scales)
    m = recover_shape_and_motion(X, camera='weak-perspective', sigma=0.1)
    assert m.degenerate == 'general'
    assert relative_rotation_error_deg(m.rotations, R) < 1.0
    np.testing.assert_allclose(m.scales / m.scales[0], scales / scales[0], rtol=2e-3)
    np.testing.assert_allclose(m.translations[:, 2] * m.scales, 1.0)
    # Orthography cannot explain the zoom.
    assert recover_shape_and_motion(X, sigma=0.1).residual > 5 * m.residual


def test_metric_upgrade_undoes_an_affine_ambiguity():
    _, R, S, _ = rigid_body(3, noise=0.0)
    M = np.concatenate([R[:, 0], R[:, 1]])                               # true 2F x 3 motion
    B = np.array([[2.0, 0.3, -1.0], [0.1, 0.5, 0.2], [0.7, -0.4, 1.5]])
    A = metric_upgrade(M @ B)
    M_rec = M @ B @ A
    G = np.linalg.lstsq(M, M_rec, rcond=None)[0]                         # M_rec = M G, G orthogonal
    np.testing.assert_allclose(G @ G.T, np.eye(3), atol=1e-9)
    with pytest.raises(ValueError, match='camera'):
        metric_upgrade(M, camera='perspective')


def test_degenerate_groups_give_no_nan():
    planar, *_ = rigid_body(1, planar=True)
    translating = np.repeat(planar[:1], 30, axis=0) + np.arange(30.0)[:, None, None]
    rng = np.random.default_rng(0)
    line_pts = np.outer([1.0, 0.5, 0.2], rng.uniform(-50, 50, 10))
    R = Rotation.from_rotvec(np.outer(np.linspace(0, 1, 20), [0.1, 0.9, 0.3])).as_matrix()
    linear = np.einsum('fij,jp->fpi', R[:, :2], line_pts) + 300.0
    cases = {'planar': (planar, 'planar'), 'translating': (translating, 'translational'),
             'linear': (linear, 'linear'), 'three points': (planar[:, :3], 'planar'),
             'one point': (planar[:, :1], 'translational'), 'one frame': (planar[:1], 'translational')}
    for name, (X, kind) in cases.items():
        m = recover_shape_and_motion(X, sigma=0.1)
        assert m.degenerate == kind, name
        for value in (m.rotations, m.translations, m.shape, m.scales):
            assert np.isfinite(value).all(), name
        assert_proper_rotations(m.rotations)
        if name != 'planar':   # undetermined: identity
            np.testing.assert_allclose(m.rotations, np.broadcast_to(np.eye(3), m.rotations.shape))


def test_partly_observed_points_get_a_position():
    X, R, S, _ = rigid_body(2)
    X[:10, 0] = np.nan
    X[:, 1] = np.nan
    m = recover_shape_and_motion(X, sigma=0.1)
    assert np.isfinite(m.shape).all() and np.isfinite(m.rotations).all()
    full = recover_shape_and_motion(X[:, 2:], sigma=0.1)
    assert relative_rotation_error_deg(m.rotations, R) < 1.0
    # Complete points alone fix the factorization; the partial one is placed afterwards.
    np.testing.assert_allclose(m.shape[:, 2:], full.shape, atol=1e-9)
    # The origin is the centroid of the fully observed points.
    truth0 = R[0] @ (S[:, 0] - S[:, 2:].mean(axis=1))
    assert min(np.abs(D @ m.shape[:, 0] - truth0).max() for D in (np.eye(3), MIRROR)) < 1.5
    np.testing.assert_array_equal(m.shape[:, 1], 0.0)


def test_bad_input():
    with pytest.raises(ValueError, match=r'\(F, P, 2\)'):
        recover_shape_and_motion(np.zeros((4, 5)))
    with pytest.raises(ValueError, match='camera'):
        recover_shape_and_motion(np.zeros((4, 5, 2)), camera='pinhole')


def test_planar_object_rotations_section_8():
    """Planes are ill-conditioned (tilt sign per frame, weak constraints): most, not all, succeed."""
    errors = []
    for seed in range(10):
        X, R, S, _ = rigid_body(seed, planar=True, noise=0.05)
        m = recover_shape_and_motion(X, sigma=0.05)
        assert m.degenerate == 'planar' and m.rank == 2
        assert_proper_rotations(m.rotations)
        np.testing.assert_allclose(m.rotations[0], np.eye(3), atol=1e-12)
        # The plane comes back flat: its points span two directions only.
        assert np.linalg.svd(m.shape, compute_uv=False)[2] / np.sqrt(40) < 0.5   # rms px off-plane
        assert m.residual < 0.25                                     # pixels, noise 0.05
        errors.append(relative_rotation_error_deg(m.rotations, R))
    assert sum(e < 2.0 for e in errors) >= 8, np.round(errors, 2)   # measured 8 of 10
    # Noise-free, the plane's rotations are exact.
    X, R, _, _ = rigid_body(7, planar=True, noise=0.0)
    assert relative_rotation_error_deg(recover_shape_and_motion(X, sigma=1e-3).rotations, R) < 1e-3


def planar_fit_errors(cases, sigma):
    """Relative rotation errors (deg) of recover_shape_and_motion on (X, R) cases, each fitted as a plane."""
    errors = []
    for X, R in cases:
        m = recover_shape_and_motion(X, sigma=sigma)
        assert m.degenerate == 'planar'
        errors.append(relative_rotation_error_deg(m.rotations, R))
    return np.array(errors)


def rolling_strip(seed, F=30, P=40, noise=0.05, roll=30.0, width=40.0):
    """(F, P, 2) pixels of a strip 300 px long and 2 width px wide rolling about its length from
    face-on by `roll` deg, turning in the image by 10 deg; true R (F, 3, 3)."""
    rng = np.random.default_rng(seed)
    S = np.vstack([rng.uniform(-150, 150, P), rng.uniform(-width, width, P), np.zeros(P)])
    S -= S.mean(axis=1, keepdims=True)
    t = np.linspace(0.0, 1.0, F)
    R = (Rotation.from_euler('z', (10.0 * t + rng.uniform(0, 90))[:, None], degrees=True)
         * Rotation.from_euler('x', (roll * t)[:, None], degrees=True)).as_matrix()
    centre = rng.uniform(200, 400, 2) + np.outer(t, [20.0, -10.0])
    X = np.einsum('fij,jp->fpi', R[:, :2], S) + centre[:, None, :]
    return X + rng.normal(scale=noise, size=X.shape), R


def test_a_strip_rolling_about_its_length_is_posed_from_its_face_on_frame(monkeypatch):
    # Its constraints hold for a whole family of tilts (wide and steep .. narrow and edge-on).
    # Least squares alone takes the edge-on end in 7 of these 12 windows, where the 30 deg roll
    # reads as ~0 (29.4 deg errors); from there the least tilted member, frame 0 face-on, is
    # taken (_least_tilt; measured 0.6-1.8 deg). Windows that least squares leaves inside the
    # family keep their fit (5.1-15.1 deg: the data do not tell).
    import ms_ros.core.shape_motion as sm

    e = planar_fit_errors((rolling_strip(seed) for seed in range(12)), sigma=0.05)
    monkeypatch.setattr(sm, '_least_tilt', lambda A, G, l, cost: l)
    e_ls = planar_fit_errors((rolling_strip(seed) for seed in range(12)), sigma=0.05)
    edge_on = e_ls > 20.0
    assert np.count_nonzero(edge_on) >= 5, np.round(e_ls, 2)
    assert e[edge_on].max() < 3.0, np.round(e, 2)
    assert np.all(e[~edge_on] <= e_ls[~edge_on] + 0.1), (np.round(e, 2), np.round(e_ls, 2))


def test_noise_model_decides_the_degeneracy():
    X, _, _, _ = rigid_body(5, noise=0.1)
    assert recover_shape_and_motion(X, sigma=np.full(40, 0.1)).degenerate == 'general'
    # Declared noise far above the motion: nothing is distinguishable from a translation.
    assert recover_shape_and_motion(X, sigma=np.full(40, 500.0)).degenerate == 'translational'


def test_planar_refinement_reaches_the_least_squares_minimum():
    """The analytic-Jacobian LM of planar_metric_upgrade lands where scipy's least_squares does."""
    from scipy.optimize import least_squares

    from ms_ros.core.shape_motion import planar_metric_upgrade
    for seed in range(4):
        X, *_ = rigid_body(seed, planar=True, noise=0.05)
        C = X - X.mean(axis=1, keepdims=True)
        Wr = np.concatenate([C[:, :, 0], C[:, :, 1]])
        U, s, _ = np.linalg.svd(Wr, full_matrices=False)
        M_hat = U[:, :2] * np.sqrt(s[:2])
        B = planar_metric_upgrade(M_hat)
        A = np.stack([M_hat[:30], M_hat[30:]], axis=1)

        def residual(l):
            N = A @ np.array([[l[0], l[1]], [l[1], l[2]]]) @ np.transpose(A, (0, 2, 1))
            return np.linalg.eigvalsh(N)[:, 1] - 1.0
        L = B @ B.T
        ref = least_squares(residual, [L[0, 0], L[0, 1], L[1, 1]], method='lm').x
        np.testing.assert_allclose([L[0, 0], L[0, 1], L[1, 1]], ref, rtol=1e-6)
        # The minimum: every frame's largest in-plane singular value near 1.
        assert np.abs(residual(ref)).max() < 0.02


def test_gram_singular_values_match_the_svd():
    from ms_ros.core.shape_motion import svd_by_gram
    rng = np.random.default_rng(0)
    for shape in ((60, 150), (60, 20)):
        W = rng.normal(size=(shape[0], 3)) @ rng.normal(size=(3, shape[1])) * 50 + rng.normal(size=shape)
        U, s, _ = np.linalg.svd(W, full_matrices=False)
        s_all, U_all = svd_by_gram(W)
        np.testing.assert_allclose(s_all, s, rtol=1e-8, atol=1e-6)
        s_top, U_top = svd_by_gram(W, top=3)
        np.testing.assert_allclose(s_top[:3], s[:3], rtol=1e-10)
        np.testing.assert_allclose(s_top[3] ** 2, np.sum(s[3:] ** 2), rtol=1e-6)   # the tail energy
        for U_g in (U_all[:, :3], U_top[:, :3]):
            np.testing.assert_allclose(np.abs(np.sum(U_g * U[:, :3], axis=0)), 1.0, atol=1e-8)


def near_frontal_plane(seed, F=30, P=200, noise=0.5, drift=0.0):
    """(F, P, 2) pixels of a 208 x 176 px plane whose normal passes ~4 deg from the optical axis.

    Its two tilt branches (R_f, D R_f D) then lie only ~8 deg apart in every frame: the
    planar-linear scene's plane. drift adds a random walk per feature (a KLT tracker's drift).
    """
    rng = np.random.default_rng(seed)
    S = np.vstack([rng.uniform(-104, 104, P), rng.uniform(-88, 88, P), np.zeros(P)])
    S -= S.mean(axis=1, keepdims=True)
    t = np.arange(F) - F / 2
    R = Rotation.from_rotvec(np.column_stack([np.full(F, 0.07), 0.004 * t, 0.002 * t])).as_matrix()
    return tracked_image(rng, R, S, noise, drift), R


def tracked_image(rng, R, S, noise, drift):
    """(F, P, 2) orthographic image of S (3, P) under rotations R about (300, 240) px, with white
    noise and, if drift, a random walk per feature (a KLT tracker's drift)."""
    X = np.einsum('fij,jp->fpi', R[:, :2], S) + np.array([300.0, 240.0])
    X = X + rng.normal(scale=noise, size=X.shape)
    if drift:
        X = X + np.cumsum(rng.normal(scale=drift, size=X.shape), axis=0)
    return X


def test_near_fronto_parallel_plane_keeps_one_tilt_branch():
    # One frame whose tilt the noise shrinks let the frame-by-frame choice cross to the other
    # branch for the rest of the window (3 of these 10 windows: 8 deg errors before the fix).
    errors = planar_fit_errors((near_frontal_plane(seed) for seed in range(10)), sigma=0.5)
    assert max(errors) < 5.5 and np.median(errors) < 4.0, np.round(errors, 2)   # measured max 4.4


def test_near_face_on_rotation_rows_are_completed_together():
    # The rows i, j of a plane's rotation from their in-plane parts N_f. Completing each row
    # on its own (i_z = sqrt(1 - |n_i|^2)) clipped one of them to 0 whenever noise lifted its
    # norm past 1, which near face-on is every other frame: the normal's image direction then
    # came out 9.1 deg off in median (p90 29) on these frames, against 4.9 (p90 19) now.
    from ms_ros.core.shape_motion import _complete_planar_rows
    rng = np.random.default_rng(3)
    F = 200
    tilt = np.radians(rng.uniform(2, 6, F))
    azimuth, spin = rng.uniform(0, 2 * np.pi, (2, F))
    R = (Rotation.from_rotvec(np.column_stack([tilt * np.cos(azimuth), tilt * np.sin(azimuth), np.zeros(F)]))
         * Rotation.from_rotvec(np.column_stack([np.zeros((F, 2)), spin]))).as_matrix()
    i, j, _ = _complete_planar_rows(R[:, :2, :2] + rng.normal(scale=5e-4, size=(F, 2, 2)))
    np.testing.assert_allclose(np.sum(i * j, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(i, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(j, axis=1), 1.0, atol=1e-12)
    x, x_true = np.column_stack([i[:, 2], j[:, 2]]), R[:, :2, 2]
    cos = np.abs(np.sum(x * x_true, axis=1)) / np.linalg.norm(x, axis=1) / np.linalg.norm(x_true, axis=1)
    error = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert np.median(error) < 6.0 and np.percentile(error, 90) < 25.0, (np.median(error), np.percentile(error, 90))


def test_tilt_branches_follow_a_crossing_of_the_fronto_parallel_pose():
    from ms_ros.core.shape_motion import _continuous_mirrors
    F = 40
    t = np.arange(F) - 17.3
    # The normal sweeps straight through the optical axis: both branches touch once.
    R = Rotation.from_rotvec(np.column_stack([0.004 * t, 0.003 * t, 0.002 * t + 0.3])).as_matrix()
    rng = np.random.default_rng(1)
    flip = rng.random(F) < 0.5
    scrambled = np.where(flip[:, None, None], MIRROR @ R @ MIRROR, R)
    noisy = (Rotation.from_matrix(scrambled) * Rotation.from_rotvec(rng.normal(scale=0.003, size=(F, 3)))).as_matrix()
    out = _continuous_mirrors(noisy)
    # One branch throughout (either: mirroring every frame is the global depth mirror).
    same = [np.degrees(np.arccos(np.clip((np.trace(out[f] @ R[f].T) - 1) / 2, -1, 1))) < 2.0 for f in range(F)]
    mirrored = [np.degrees(np.arccos(np.clip((np.trace(out[f] @ (MIRROR @ R[f] @ MIRROR).T) - 1) / 2, -1, 1))) < 2.0
                for f in range(F)]
    assert all(same) or all(mirrored)


def test_flat_object_under_tracker_drift_is_solved_as_a_plane():
    # A KLT tracker's drift is correlated in time and fills a third direction of W* far above
    # the sigma it reports, so the rank test calls a plane rank 3; its general metric upgrade
    # then turns the drift into depth (6-7 deg errors before, or a singular shape solve).
    errors = []
    for seed in range(10):
        X, R = near_frontal_plane(seed, drift=0.03)
        m = recover_shape_and_motion(X, sigma=0.1)
        assert m.degenerate == 'planar'
        for value in (m.rotations, m.translations, m.shape):
            assert np.isfinite(value).all()
        errors.append(relative_rotation_error_deg(m.rotations, R))
    assert max(errors) < 5.5 and np.median(errors) < 4.0, np.round(errors, 2)    # measured max 4.6
    # A box is not flat however little of it turns: it stays general.
    X, R, _, _ = rigid_body(3, spin=0.2)
    assert recover_shape_and_motion(X, sigma=0.1).degenerate == 'general'


def thin_body(seed, F=45, P=80, depth=3.0, noise=0.3, drift=0.0):
    """(F, P, 2) pixels of a 300 x 40 px strip +-depth px thick, turning slowly; true R.

    drift adds a random walk per feature (a KLT tracker's drift)."""
    rng = np.random.default_rng(seed)
    S = np.vstack([rng.uniform(-150, 150, P), rng.uniform(-20, 20, P), rng.uniform(-depth, depth, P)])
    S -= S.mean(axis=1, keepdims=True)
    t = np.arange(F) - F / 2
    R = (Rotation.from_rotvec(np.column_stack([0.004 * t, 0.005 * t, 0.006 * t]))
         * Rotation.from_rotvec([0.3, 0.2, 1.4])).as_matrix()
    return tracked_image(rng, R, S, noise, drift), R


def test_a_thin_body_whose_third_direction_is_drift_is_solved_as_a_plane():
    # Its W* has s_3/s_2 = 0.017-0.021, above FLAT_RATIO: without the drift test all six are
    # fitted general (2.8-6.5 deg), with it planar (2.5-5.4 deg).
    import ms_ros.core.shape_motion as sm
    for seed in range(6):
        X, R = thin_body(seed, drift=0.05)
        m = recover_shape_and_motion(X, sigma=0.3)
        assert m.degenerate == 'planar', seed
        assert np.isfinite(m.rotations).all() and relative_rotation_error_deg(m.rotations, R) < 8.0
    # White noise of the same weight (s_3/s_2 = 0.023-0.029, s_4/s_3 = 0.59-0.63) is not drift:
    # the body's little depth is real and it stays general.
    for seed in range(6):
        X, _ = thin_body(seed, depth=5.0, noise=0.6)
        assert recover_shape_and_motion(X, sigma=0.6).degenerate == 'general', seed
    # The third direction's singular values alone do not tell the two apart.
    X, _ = thin_body(0, drift=0.05)
    reg = sm._register(X, 0.3)
    assert reg.s[2] < sm.DRIFT_FLAT_RATIO * reg.s[1] and reg.s[3] > sm.DRIFT_TAIL * reg.s[2]


def test_shape_solve_survives_views_without_depth():
    from ms_ros.core.shape_motion import _shape_from_motion
    R = np.broadcast_to(np.eye(3), (10, 3, 3))              # the same view in every frame
    C = np.random.default_rng(0).normal(size=(10, 8, 2))
    S = _shape_from_motion(R, np.ones(10), C)
    assert np.isfinite(S).all()
    np.testing.assert_allclose(S[:2], C.mean(axis=0).T, atol=1e-6)
    np.testing.assert_allclose(S[2], 0.0, atol=1e-6)


def _turning_plane(seed, F=30, noise=0.3, growth=0.004):
    """A fronto-parallel textured plane turning 1.7 deg over the window while its image grows by
    `growth` (a camera moving towards it: the moving-camera scene's background)."""
    rng = np.random.default_rng(seed)
    S = np.vstack([rng.uniform(-300, 300, 80), rng.uniform(-220, 220, 80), np.zeros(80)])
    w = rng.normal(size=3) * np.array([1, 1, 0.3])
    R = Rotation.from_rotvec(np.outer(np.linspace(0, 1, F), w * 0.03 / np.linalg.norm(w))).as_matrix()
    s = np.linspace(1 - growth / 2, 1 + growth / 2, F)
    X = s[:, None, None] * np.einsum('fij,jp->fpi', R[:, :2], S) + np.array([320.0, 240.0])
    return X + rng.normal(scale=noise, size=X.shape), R, s


def test_a_growing_plane_under_weak_perspective_is_posed_and_scaled_per_frame():
    # A 0.4 % growth over the window: each frame's in-plane block is normalised by its largest
    # singular value, so the growth is read as scale and not as tilt (with the rows completed one
    # by one and no such normalisation 3 of these seeds were 3.5-6.8 deg off; a linear scale
    # trend fitted into the constraints brought them to 2.5-3.0). Measured: max 2.31 deg, scales
    # within 0.0008 of the truth.
    for seed in range(8):
        X, R, s = _turning_plane(seed)
        wp = recover_shape_and_motion(X, camera='weak-perspective', sigma=0.3)
        ortho = recover_shape_and_motion(X, camera='orthographic', sigma=0.3)
        assert wp.degenerate == 'planar'
        assert_proper_rotations(wp.rotations)
        # The same rotations (up to the depth mirror, which the scaled shape decides anew).
        assert (np.allclose(wp.rotations, ortho.rotations, atol=1e-9)
                or np.allclose(MIRROR @ wp.rotations @ MIRROR, ortho.rotations, atol=1e-9))
        np.testing.assert_allclose(ortho.scales, 1.0)
        assert relative_rotation_error_deg(wp.rotations, R) < 3.0
        np.testing.assert_allclose(wp.scales, s / s.mean(), atol=0.0015)
        np.testing.assert_allclose(wp.translations[:, 2], 1.0 / wp.scales)


def test_a_plane_of_constant_scale_keeps_a_constant_scale():
    for seed in range(4):
        X, R, _ = _turning_plane(seed, growth=0.0)
        wp = recover_shape_and_motion(X, camera='weak-perspective', sigma=0.3)
        np.testing.assert_allclose(wp.scales, 1.0, atol=0.001)
