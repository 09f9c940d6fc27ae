"""A scene's tracker output frame by frame, for feeding OnlineSegmenter in line (no bags, no DDS).

Each generator yields (ids (N,) int64, u (N,), v (N,), sigma (N,), truth (N,): the true object
of each feature, -1 for none) per frame: the ideal tracker of `ms-synth --features`, or the
rendered images through the KLT tracker (the image bags' pipeline), truth from the id mask.
"""
import numpy as np

from ms_ros.core.replay_scoring import truth_from_mask
from ms_ros.synth.bags import FeatureTracks
from ms_ros.tracking.klt import KLTTracker
from msg_conversions.image import to_gray8


def feature_frames(scene, frames, keep=None):
    """The ideal tracker's features (ms-synth --features: the same generator and rng). keep(k)
    False: None in frame k's place (the generator still steps, so later frames are unchanged)."""
    tracks = FeatureTracks(scene, np.random.default_rng([scene.seed, 0xFEA7]))
    for k in range(frames):
        ids, uv, sigma, labels = tracks.step(k)
        if keep is not None and not keep(k):
            yield None
            continue
        yield np.asarray(ids, np.int64), uv[:, 0], uv[:, 1], sigma, np.asarray(labels)


def klt_frames(scene, frames, keep=None, **tracker_args):
    """The KLT tracker's features on the rendered frames, truth from the id mask; tracker_args:
    KLTTracker keyword arguments. keep(k) False: frame k is dropped before the tracker (a
    camera stream that loses frames), and None is yielded in its place."""
    tracker = KLTTracker(**tracker_args)
    for k in range(frames):
        if keep is not None and not keep(k):
            yield None
            continue
        image, mask = scene.render(k)
        f = tracker.step(to_gray8(image, scene.encoding))
        u, v = f['u'].astype(float), f['v'].astype(float)
        yield f['id'].astype(np.int64), u, v, f['sigma'].astype(float), truth_from_mask(u, v, mask)
