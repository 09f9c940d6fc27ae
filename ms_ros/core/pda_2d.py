"""2-D motion models as hyperplanes in C^2, C^3, C^4 (Vidal & Ma 2006, section 3, Table 1).

Each class takes one pair of views (x1, x2), (N, 2) pixels, or with flow=True reads
u = x2 - x1 as optical flow at x = x1 (sections 3.1.2, 3.2.2, 3.3.2). Points are
complex numbers u + iv. Coordinates are normalised (centroid to 0, mean distance
sqrt(2), Hartley) so that kappa and delta do not depend on pixel units; `to_pixels`
maps parameters back.
"""
import numpy as np

from ms_ros.core import gpca


def _complex(x):
    return x[:, 0] + 1j * x[:, 1]


def complex_normaliser(z):
    """(centre, scale) with scale * (z - centre) of mean modulus sqrt(2) (Hartley normalisation)."""
    c = np.mean(z)
    d = np.mean(np.abs(z - c))
    return c, (np.sqrt(2) / d if d > 1e-12 else 1.0)


class _HyperplaneModel:
    """Common PDA / least-squares machinery of the 2-D models (Algorithm 1 with Pi = [I_{K-1} 0])."""
    K = None
    min_points = 1
    dof = 2  # a residual is a 2-D image displacement
    normalisation = 'last'

    @classmethod
    def min_correspondences(cls, n):
        """M_n(K): measurements needed for L_n c = 0 to determine c (section 2.2)."""
        return gpca.n_monomials(n, cls.K)

    def embed(self):
        raise NotImplementedError

    def select_n(self, kappa, n_max):
        """n from eq. 8."""
        Z = self.embed()
        return gpca.select_n(lambda i: gpca.embedded_data_matrix(Z, i), kappa, n_max, Z.shape[0])[0]

    def initialise(self, n, delta):
        """Parameters of the n motions from the normals of Algorithm 1."""
        res = gpca.pda(self.embed(), n=n, delta=delta, normalisation=self.normalisation)
        return [self.from_normal(b) for b in res.normals]

    def _design(self):
        raise NotImplementedError

    def fit(self, w, prev=None):
        """Weighted least squares of one motion: minimise sum_j w_j |target_j - design_j a|^2."""
        A, t = self._design()
        sw = np.sqrt(np.maximum(w, 0))
        coef, *_ = np.linalg.lstsq(A * sw[:, None], t * sw, rcond=None)
        return coef

    def residuals(self, coef):
        """|target - design a| in normalised units (image displacement error)."""
        A, t = self._design()
        return np.abs(t - A @ coef)


class Translational2D(_HyperplaneModel):
    """x2 = x1 + T_i (eq. 14) as hyperplanes [T_i 1] [1, -(x2 - x1)]^T = 0 in C^2 (eq. 15)."""
    K = 2

    def __init__(self, x1, x2, flow=False):
        # Flow and feature displacement are the same quantity here (section 3.1.2).
        x1 = np.asarray(x1, float)
        d = _complex(np.asarray(x2, float) - x1)
        # Displacements are scaled like the positions (Hartley scale of x1), not to unit size:
        # scaling them to unit size would blow a single translation's noise up to O(1)
        # and defeat the model selection of eq. 8.
        self.centre = np.mean(d)
        self.scale = complex_normaliser(_complex(x1))[1]
        self.d = self.scale * (d - self.centre)
        self.pixel_scale = self.scale
        self.flow = flow

    def embed(self):
        return np.stack([np.ones_like(self.d), -self.d], axis=1)

    def from_normal(self, b):
        """T_i = b_i1 with b_i2 = 1 (eq. 16)."""
        return np.array([b[0]])

    def _design(self):
        return np.ones((self.d.size, 1), complex), self.d

    def to_pixels(self, coef):
        """{'T': (2,)} pixel translation (eq. 16)."""
        T = coef[0] / self.scale + self.centre
        return {'T': np.array([T.real, T.imag])}


class _Affinelike(_HyperplaneModel):
    def __init__(self, x1, x2, flow=False):
        x1 = np.asarray(x1, float)
        x2 = np.asarray(x2, float)
        p = _complex(x1)
        q = _complex(x2 - x1) if flow else _complex(x2)
        self.flow = flow
        self.cp, self.sp = complex_normaliser(p)
        self.cq, self.sq = complex_normaliser(q)
        self.p = self.sp * (p - self.cp)
        self.q = self.sq * (q - self.cq)
        self.pixel_scale = self.sq


class Similarity2D(_Affinelike):
    """x2 = lambda_i R_i x1 + T_i (eq. 18) as hyperplanes [lambda R, T, 1] [x1, 1, -x2]^T = 0 in C^3 (eq. 19)."""
    K = 3
    min_points = 2

    def embed(self):
        return np.stack([self.p, np.ones_like(self.p), -self.q], axis=1)

    def from_normal(self, b):
        """(lambda_i R_i, T_i) = (b_i1, b_i2) (eq. 20)."""
        return np.array([b[0], b[1]])

    def _design(self):
        return np.stack([self.p, np.ones_like(self.p)], axis=1), self.q

    def to_pixels(self, coef):
        """{'lambda', 'theta', 'R' (2,2), 'T' (2,)} in pixels (eq. 20); for flow, of u = lambda R x + T."""
        a = coef[0] * self.sp / self.sq
        t = self.cq - a * self.cp + coef[1] / self.sq
        lam, th = float(np.abs(a)), float(np.angle(a))
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        return {'lambda': lam, 'theta': th, 'R': R, 'T': np.array([t.real, t.imag])}


class Affine2D(_Affinelike):
    """x2 = A_i [x1; 1] (eq. 21) as hyperplanes [a_i^T 1] [x1, 1, -x2]^T = 0 in C^4 (eqs. 22-23)."""
    K = 4
    min_points = 3

    def embed(self):
        return np.stack([self.p.real + 0j, self.p.imag + 0j, np.ones_like(self.p), -self.q], axis=1)

    def from_normal(self, b):
        """a_i = b_i[:3] (eq. 24)."""
        return np.array(b[:3])

    def _design(self):
        P = np.stack([self.p.real, self.p.imag, np.ones(self.p.size)], axis=1).astype(complex)
        return P, self.q

    def to_pixels(self, coef):
        """{'A': (2, 3)} in pixels (eq. 24); for flow, of u = A [x; 1]."""
        a1, a2, a3 = coef * 1.0
        s = self.sp / self.sq
        al = np.array([a1 * s, a2 * s,
                       self.cq + (a3 - (a1 * self.cp.real + a2 * self.cp.imag) * self.sp) / self.sq])
        return {'A': np.stack([al.real, al.imag])}
