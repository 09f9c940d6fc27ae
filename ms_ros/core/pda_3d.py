"""3-D motion models: epipoles, multibody fundamental matrix, multibody homography.

Vidal & Ma 2006, section 4 and Table 1. Each class takes one pair of views
(x1, x2), (N, 2) pixels, Hartley-normalises them (so kappa, delta and the
residuals do not depend on pixel units), and offers the interface used by
pda_em and pda_segmenters: select_n, initialise, fit, residuals, to_pixels.
"""
import cv2
import numpy as np

from ms_ros.core import gpca
from ms_ros.core.pda_em import refit_hard, residual_matrix


def hartley_transform(x):
    """3x3 similarity moving the centroid of x (N, 2) to 0 and the mean distance to sqrt(2)."""
    c = x.mean(axis=0)
    d = np.mean(np.linalg.norm(x - c, axis=1))
    s = np.sqrt(2) / d if d > 1e-12 else 1.0
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def homogeneous(x, T=None):
    """(N, 3) homogeneous points, optionally transformed by T."""
    xh = np.column_stack([x, np.ones(len(x))])
    return xh if T is None else xh @ T.T


def kron_rows(A, B):
    """Row-wise Kronecker product (a_j kron b_j)^T: the rows of L_n in eqs. 30 and 37."""
    return np.einsum('na,nb->nab', A, B).reshape(A.shape[0], -1)


def _unit(v, axis=-1):
    return v / np.maximum(np.linalg.norm(v, axis=axis, keepdims=True), 1e-300)


def sampson_epipolar(F, x1, x2):
    """First-order geometric distance of (x1, x2) to x2^T F x1 = 0 (Sampson, HZ 11.9)."""
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    e = np.sum(x2 * Fx1, axis=1)
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return np.abs(e) / np.sqrt(np.maximum(den, 1e-300))


def _skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


class Translational3D:
    """x2^T [T_i]_x x1 = 0 (eq. 26): epipolar lines l = x1 x x2 on planes of R^3 with normals T_i.

    flow=True reads u = x2 - x1 as optical flow and uses l = x x [u, 0] (section 4.1.2).
    """
    K = 3
    min_points = 2
    dof = 1

    def __init__(self, x1, x2, flow=False):
        x1 = np.asarray(x1, float)
        x2 = np.asarray(x2, float)
        self.flow = flow
        # One transform for both views keeps the constraint purely translational:
        # H^-T [T]_x H^-1 ~ [H T]_x, so the normalised epipole is H T.
        self.T = hartley_transform(x1 if flow else np.vstack([x1, x2]))
        self.x1 = homogeneous(x1, self.T)
        if flow:
            self.x2 = np.column_stack([(x2 - x1) * self.T[0, 0], np.zeros(len(x1))])
        else:
            self.x2 = homogeneous(x2, self.T)
        self.lines = np.cross(self.x1, self.x2)
        self.pixel_scale = self.T[0, 0]

    @classmethod
    def min_correspondences(cls, n):
        """M_n(3) epipolar lines (section 4.1.1)."""
        return gpca.n_monomials(n, 3)

    def embed(self):
        return self.lines

    def select_n(self, kappa, n_max):
        """n from eq. 8 applied to the epipolar lines."""
        Z = self.lines
        return gpca.select_n(lambda i: gpca.embedded_data_matrix(Z, i), kappa, n_max, len(Z))[0]

    def initialise(self, n, delta):
        """Epipoles T_i = Dp_n(y_i) / ||Dp_n(y_i)|| (eq. 27), Algorithm 1 with Pi = I_3."""
        res = gpca.pda(self.lines, n=n, delta=delta, normalisation='norm')
        return [b.real for b in res.normals]

    def residuals(self, t):
        """Sampson distance to x2^T [T]_x x1 = 0, normalised units."""
        return sampson_epipolar(_skew(t), self.x1, self.x2)

    def fit(self, w, prev=None):
        """Weighted least squares epipole: min sum w_j (T^T l_j)^2 / den_j(prev) (Sampson-weighted)."""
        if prev is None:
            den = np.sum(self.lines ** 2, axis=1)
        else:
            F = _skew(prev)
            Fx1, Ftx2 = self.x1 @ F.T, self.x2 @ F
            den = np.sum(Fx1[:, :2] ** 2, axis=1) + np.sum(Ftx2[:, :2] ** 2, axis=1)
        sw = np.sqrt(np.maximum(w, 0) / np.maximum(den, 1e-12))
        _, _, Vt = np.linalg.svd(self.lines * sw[:, None], full_matrices=False)
        return Vt[-1]

    def to_pixels(self, t):
        """{'epipole': (3,) unit vector, pixel homogeneous coordinates} (eq. 27)."""
        e = np.linalg.solve(self.T, t)
        e = e / np.linalg.norm(e)
        return {'epipole': e * (np.sign(e[2]) if abs(e[2]) > 1e-12 else 1.0)}


class Fundamental:
    """prod_i x2^T F_i x1 = v_n(x2)^T F v_n(x1) = 0 (eqs. 29-30): the multibody fundamental matrix."""
    min_points = 8
    dof = 1

    def __init__(self, x1, x2, flow=False):
        x1 = np.asarray(x1, float)
        x2 = np.asarray(x2, float)
        # With flow, x2 = x + u is the same correspondence: nothing changes (flow is kept for the API).
        self.T1, self.T2 = hartley_transform(x1), hartley_transform(x2)
        self.x1, self.x2 = homogeneous(x1, self.T1), homogeneous(x2, self.T2)
        self.pixel_scale = float(np.sqrt(self.T1[0, 0] * self.T2[0, 0]))
        self.flow = flow

    @classmethod
    def min_correspondences(cls, n):
        """M_n(3)^2 image pairs for the multibody fundamental matrix (section 4.2), and 8 per motion."""
        return max(gpca.n_monomials(n, 3) ** 2, 8 * n)

    def embedded(self, n):
        """L_n with rows (v_n(x2) kron v_n(x1))^T (section 4.2)."""
        return kron_rows(gpca.veronese(self.x2, n), gpca.veronese(self.x1, n))

    def select_n(self, kappa, n_max):
        """n from eq. 32: the eq. 8 criterion on the Kronecker-embedded L_i, with M_i(3)^2 columns.

        The printed eq. 32 puts sigma_{M_i(3)} in the numerator; the smallest singular value
        sigma_{M_i(3)^2} (as in eqs. 8 and 39) is what measures the fit and is used here.
        """
        return gpca.select_n(self.embedded, kappa, n_max, len(self.x1))[0]

    def multibody(self, n):
        """The multibody fundamental matrix (M_n(3) x M_n(3)), least squares of L_n f = 0."""
        M = gpca.n_monomials(n, 3)
        return gpca.null_vector(self.embedded(n)).reshape(M, M)

    def epipolar_lines(self, n, Fm, view=2):
        """Epipolar lines from the derivative of v_n(x2)^T F v_n(x1) (eq. 33), in view 2 or view 1."""
        V1, V2 = gpca.veronese(self.x1, n), gpca.veronese(self.x2, n)
        if view == 2:
            return np.einsum('nmk,nm->nk', gpca.veronese_jacobian(self.x2, n), V1 @ Fm.T)
        return np.einsum('nmk,nm->nk', gpca.veronese_jacobian(self.x1, n), V2 @ Fm)

    def initialise(self, n, delta):
        """Multibody F, epipolar lines, epipoles by PDA, grouping, eight-point per group (section 4.2).

        Lines of both views are tried (note 5: where two motions share one epipole the
        other view separates them); the grouping whose fundamental matrices fit best is kept.
        The per-group eight-point runs inside LMedS (groups from a noisy multibody F hold
        wrong points), followed by a few assign/refit rounds and _repair.
        """
        Fm = self.multibody(n)
        best = None
        for view in (2, 1):
            lines = self.epipolar_lines(n, Fm, view)
            E = gpca.pda(lines, n=n, delta=delta, normalisation='norm').normals
            # Assign to argmin_i (T_i^T l_j)^2 with unit lines, then eight-point per group.
            labels = np.argmin(np.abs(_unit(lines) @ E.T), axis=1)
            params, _ = refit_hard(self, labels, n, params=self._robust_fits(labels, n), rounds=4)
            params = self._repair(params, n)
            cost = self._cost(params)
            if best is None or cost < best[0]:
                best = (cost, params)
        return best[1]

    def _robust_fits(self, labels, n):
        """Eight-point inside LMedS (cv2.findFundamentalMat) per group: PDA groups contain wrong points."""
        out = []
        for k in range(n):
            g = labels == k
            F = None
            if g.sum() >= 8:
                F, _ = cv2.findFundamentalMat(self.x1[g, :2], self.x2[g, :2], cv2.FM_LMEDS)
            out.append(F[:3] if F is not None else self.fit(np.ones(len(labels))))
        return out

    def _cost(self, params):
        return float(np.sum(np.min(residual_matrix(self, params), axis=1) ** 2))

    def _repair(self, params, n, max_rounds=None):
        """Re-seed the weakest motion from the points no motion explains (LMedS), while the cost drops.

        With noise the multibody F of n >= 3 motions is often too poor for the epipole
        grouping to give every motion a majority of its own points; then two fits
        describe the same motion and another motion's points are left unexplained.
        """
        cost = self._cost(params)
        for _ in range(max_rounds or n):
            R = residual_matrix(self, params)
            rmin = R.min(axis=1)
            thr = 3.0 * 1.4826 * np.median(rmin)
            out = rmin > thr
            if out.sum() < max(8, 0.05 * len(rmin)):
                break
            labels = np.argmin(R, axis=1)
            # The motion with the fewest points it alone explains is the likely duplicate.
            excl = [np.sum((labels == k) & (np.sort(R, axis=1)[:, 1] > thr)) for k in range(n)]
            k = int(np.argmin(excl))
            F, _ = cv2.findFundamentalMat(self.x1[out, :2], self.x2[out, :2], cv2.FM_LMEDS)
            if F is None:
                break
            trial = list(params)
            trial[k] = F[:3]
            trial, _ = refit_hard(self, None, n, params=trial, rounds=3)
            new_cost = self._cost(trial)
            if new_cost >= cost:
                break
            params, cost = trial, new_cost
        return params

    def residuals(self, F):
        """Sampson distance, normalised units."""
        return sampson_epipolar(F, self.x1, self.x2)

    def fit(self, w, prev=None):
        """Weighted normalised eight-point algorithm with the rank-2 constraint (Hartley)."""
        den = np.ones(len(w)) if prev is None else (
            np.sum((self.x1 @ prev.T)[:, :2] ** 2, 1) + np.sum((self.x2 @ prev)[:, :2] ** 2, 1))
        den = den / np.median(den) if np.median(den) > 0 else np.ones(len(w))
        sw = np.sqrt(np.maximum(w, 0) / np.maximum(den, 1e-6))
        A = kron_rows(self.x2, self.x1) * sw[:, None]
        _, _, Vt = np.linalg.svd(A, full_matrices=False)
        U, s, Vt2 = np.linalg.svd(Vt[-1].reshape(3, 3))
        return U @ np.diag([s[0], s[1], 0]) @ Vt2

    def to_pixels(self, F):
        """{'F': (3,3) pixel fundamental matrix, unit norm; 'epipole' (view 2) and 'epipole_1' (view 1)}."""
        Fp = self.T2.T @ F @ self.T1
        Fp = Fp / np.linalg.norm(Fp)
        U, _, Vt = np.linalg.svd(Fp)
        return {'F': Fp, 'epipole': U[:, 2], 'epipole_1': Vt[2]}


# Rows (a, b) complexified and the remaining real row c (section 4.3.3, Theorem 1).
COMPLEXIFICATIONS = ((0, 1, 2), (1, 2, 0), (0, 2, 1))


class Homography:
    """x2 ~ H_i x1 (eq. 34) through complex homographies w2^T H^{a,b} x1 = 0 (eqs. 35-41).

    complexification: 'all' (default: each of the three of Theorem 1, alone and
    combined, keeping the grouping the homographies fit best) or one of (0, 1),
    (1, 2), (0, 2) (rows complexified, 0-based).
    """
    min_points = 4
    dof = 2

    def __init__(self, x1, x2, flow=False, complexification='all'):
        x1 = np.asarray(x1, float)
        x2 = np.asarray(x2, float)
        self.T1, self.T2 = hartley_transform(x1), hartley_transform(x2)
        self.x1, self.x2 = homogeneous(x1, self.T1), homogeneous(x2, self.T2)
        self.pixel_scale = float(self.T2[0, 0])
        self.flow = flow
        self.complexification = complexification
        self.last_complexification_ = None

    @classmethod
    def min_correspondences(cls, n):
        """M_n(2) M_n(3) image pairs for the multibody homography (section 4.3.1), and 4 per motion."""
        return max(gpca.n_monomials(n, 2) * gpca.n_monomials(n, 3), 4 * n)

    def w2(self, cx):
        """w2 perpendicular to the complex point [x2_a + i x2_b, x2_c] (eq. 36)."""
        a, b, c = cx
        return np.stack([self.x2[:, c] + 0j, -(self.x2[:, a] + 1j * self.x2[:, b])], axis=1)

    def embedded(self, n, cx=COMPLEXIFICATIONS[0]):
        """L_n with rows (v_n(w2) kron v_n(x1))^T (section 4.3.1)."""
        return kron_rows(gpca.veronese(self.w2(cx), n), gpca.veronese(self.x1 + 0j, n))

    def select_n(self, kappa, n_max):
        """n from eq. 39 on the (1,2) complexification."""
        return gpca.select_n(self.embedded, kappa, n_max, len(self.x1))[0]

    def complex_epipoles(self, n, cx, delta):
        """Multibody homography, complex epipolar lines (eq. 40) and complex epipoles by PDA (K=3, Pi=I).

        Returns (unit lines (N, 3), epipoles (n, 3)).
        """
        W2 = self.w2(cx)
        M2, M3 = gpca.n_monomials(n, 2), gpca.n_monomials(n, 3)
        Hm = gpca.null_vector(self.embedded(n, cx)).reshape(M2, M3)
        lines = np.einsum('nmk,nm->nk', gpca.veronese_jacobian(self.x1 + 0j, n),
                          gpca.veronese(W2, n) @ Hm)
        res = gpca.pda(lines, n=n, delta=delta, normalisation='norm')
        return _unit(lines), res.normals

    def _cost(self, params):
        R = residual_matrix(self, params)
        return float(np.sum(np.min(R, axis=1) ** 2))

    def initialise(self, n, delta):
        """Group by complex epipoles (argmin |e_i^T l_j|), DLT per group; combine complexifications.

        The groupings of the three complexifications are merged (note 9, Bayes rule on
        memberships) when no single one separates the n homographies.
        """
        cxs = COMPLEXIFICATIONS if self.complexification == 'all' else [
            next(c for c in COMPLEXIFICATIONS if set(c[:2]) == set(self.complexification))]
        candidates, logps = [], []
        for cx in cxs:
            lines, E = self.complex_epipoles(n, cx, delta)
            R = np.abs(lines @ _unit(E).T)
            labels = np.argmin(R, axis=1)
            s = max(1.4826 * np.median(R.min(axis=1)), 1e-6)
            logps.append(-0.5 * (R / s) ** 2)
            params, _ = refit_hard(self, labels, n, rounds=2)
            candidates.append((self._cost(params), params, cx))
        if len(cxs) > 1:
            params = self._combined(logps, n)
            if params is not None:
                candidates.append((self._cost(params), params, 'combined'))
        cost, params, cx = min(candidates, key=lambda c: c[0])
        self.last_complexification_ = cx
        return params

    def _combined(self, logps, n):
        """Groups = the n most frequent label tuples over the complexifications (note 9)."""
        tuples = np.stack([np.argmax(lp, axis=1) for lp in logps], axis=1)
        uniq, inv, counts = np.unique(tuples, axis=0, return_inverse=True, return_counts=True)
        if len(uniq) < n:
            return None
        keep = uniq[np.argsort(-counts)[:n]]
        # Bayes rule over independent groupings: log P(group g) = sum_c log P_c(label_c(g)).
        score = np.stack([sum(lp[:, g[c]] for c, lp in enumerate(logps)) for g in keep], axis=1)
        labels = np.argmax(score, axis=1)
        params, _ = refit_hard(self, labels, n, rounds=2)
        return params

    def fit(self, w, prev=None):
        """Weighted DLT of one homography in normalised coordinates."""
        x, y = self.x1, self.x2
        z = np.zeros_like(x)
        A = np.concatenate([np.hstack([x, z, -y[:, :1] * x]), np.hstack([z, x, -y[:, 1:2] * x])])
        sw = np.sqrt(np.maximum(np.concatenate([w, w]), 0))
        _, _, Vt = np.linalg.svd(A * sw[:, None], full_matrices=False)
        return Vt[-1].reshape(3, 3)

    def residuals(self, H):
        """Transfer error |x2 - pi(H x1)|, normalised units of view 2."""
        p = self.x1 @ H.T
        w = p[:, 2:3]
        w = np.where(np.abs(w) < 1e-12, 1e-12, w)
        return np.linalg.norm(p[:, :2] / w - self.x2[:, :2], axis=1)

    def to_pixels(self, H):
        """{'H': (3,3) pixel homography, H[2,2] = 1 where possible}."""
        Hp = np.linalg.solve(self.T2, H @ self.T1)
        Hp = Hp / (Hp[2, 2] if abs(Hp[2, 2]) > 1e-12 else np.linalg.norm(Hp))
        return {'H': Hp}
