"""Trajectory files: Hopkins155-style .mat and .npz into X (F, N, 2) and optional truth labels.

Keys: `y` (pixel) or `x` (normalised), 3 x N x F homogeneous coordinates (2 x N x F is
accepted as already inhomogeneous), and `s`, one label per trajectory (optional). When both
`y` and `x` are present the pixel coordinates `y` are used: core/ works in pixels (the
per-feature `sigma` is a pixel std), and the segmentation is invariant to the per-frame
affine map between the two. A NaN coordinate means "not observed in that frame".
"""
import dataclasses
import os
import zipfile

import numpy as np

# Preferred first: pixel coordinates.
COORDINATE_KEYS = ('y', 'x')
LABEL_KEY = 's'
MIN_FRAMES = 2
MIN_FEATURES = 2


class TrajectoryFileError(ValueError):
    """A trajectory file that cannot be used; str() is one line naming the problem."""


@dataclasses.dataclass
class TrajectoryFile:
    """Contents of one trajectory file."""

    path: str
    X: np.ndarray            # (F, N, 2) float, NaN = not observed
    truth: np.ndarray = None  # (N,) int labels as stored, or None
    key: str = 'y'           # which coordinate array was used

    @property
    def n_objects_truth(self):
        """Number of distinct labels in the truth, None without truth."""
        return None if self.truth is None else int(np.unique(self.truth).size)


def _read_arrays(path):
    """dict of the arrays stored in path (.mat or .npz); TrajectoryFileError when unreadable."""
    if not os.path.exists(path):
        raise TrajectoryFileError('no such file')
    if os.path.isdir(path):
        raise TrajectoryFileError('is a directory, expected a .mat or .npz file')
    ext = os.path.splitext(path)[1].lower()
    if ext == '.npz':
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise TrajectoryFileError(f'not a readable .npz file ({_short(exc)})') from None
    if ext == '.mat':
        import scipy.io
        try:
            return scipy.io.loadmat(path)
        except NotImplementedError:
            raise TrajectoryFileError('MATLAB v7.3 (HDF5) files are not supported; save with -v7') from None
        except Exception as exc:  # scipy raises many types on corrupt files; all mean "unreadable"
            raise TrajectoryFileError(f'not a readable MATLAB file ({_short(exc)})') from None
    raise TrajectoryFileError(f'unknown file type {ext or "(no extension)"!r}, expected .mat or .npz')


def _short(exc):
    """First line of an exception message, for one-line errors."""
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:120]


def trajectories_from_homogeneous(P):
    """(3, N, F) homogeneous or (2, N, F) coordinates -> X (F, N, 2); NaN where not observed."""
    P = np.asarray(P, dtype=float)
    if P.shape[0] == 3:
        with np.errstate(divide='ignore', invalid='ignore'):
            uv = P[:2] / P[2:3]
        # A zero third coordinate is a point at infinity: not an image observation.
        uv[:, ~np.isfinite(P[2]) | (P[2] == 0)] = np.nan
    else:
        uv = P
    return np.ascontiguousarray(np.transpose(uv, (2, 1, 0)))


def load_trajectories(path):
    """Read and validate one trajectory file; TrajectoryFileError (one line) on bad input."""
    path = os.fspath(path)
    data = _read_arrays(path)
    key = next((k for k in COORDINATE_KEYS if k in data), None)
    if key is None:
        found = ', '.join(sorted(k for k in data if not k.startswith('__'))) or 'none'
        raise TrajectoryFileError(f"no coordinate array 'x' or 'y' (keys found: {found})")
    P = data[key]
    if not isinstance(P, np.ndarray) or P.dtype.kind not in 'fiu':
        raise TrajectoryFileError(f"'{key}' is not a numeric array")
    if P.ndim == 2 and P.shape[0] in (2, 3):
        raise TrajectoryFileError(f"'{key}' has shape {P.shape}: a single frame, need at least {MIN_FRAMES}")
    if P.ndim != 3 or P.shape[0] not in (2, 3):
        raise TrajectoryFileError(f"'{key}' has shape {P.shape}, expected 3 x N x F")
    P = P.astype(float)
    if np.isinf(P).any():
        raise TrajectoryFileError(f"'{key}' contains infinite values")
    X = trajectories_from_homogeneous(P)
    F, N = X.shape[:2]
    if F < MIN_FRAMES:
        raise TrajectoryFileError(f'{F} frame(s), need at least {MIN_FRAMES}')
    observed = np.isfinite(X).all(axis=2)
    if not observed.any():
        raise TrajectoryFileError('no observed coordinates (all NaN)')
    usable = int((observed.sum(axis=0) >= MIN_FRAMES).sum())
    if usable < MIN_FEATURES:
        raise TrajectoryFileError(
            f'only {usable} feature(s) observed in {MIN_FRAMES} or more frames, need at least {MIN_FEATURES}')
    truth = None
    if LABEL_KEY in data:
        truth = _validate_labels(data[LABEL_KEY], N)
    return TrajectoryFile(path=path, X=X, truth=truth, key=key)


def _validate_labels(s, N):
    """Truth labels as an (N,) int array; TrajectoryFileError when they do not fit."""
    s = np.asarray(s)
    if s.dtype.kind not in 'fiub':
        raise TrajectoryFileError("'s' is not a numeric array")
    if s.ndim > 2 or (s.ndim == 2 and 1 not in s.shape):
        raise TrajectoryFileError(f"'s' has shape {s.shape}, expected N labels")
    s = s.ravel()
    if s.size != N:
        raise TrajectoryFileError(f"'s' has {s.size} labels for {N} trajectories")
    if not np.isfinite(s.astype(float)).all() or np.any(s != np.round(s)):
        raise TrajectoryFileError("'s' labels must be finite integers")
    return s.astype(np.int64)
