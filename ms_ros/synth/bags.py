"""Write a synthetic scene as a rosbag2 (mcap) bag: images or features, with ground truth.

Stamps come from a fixed start time at 30 Hz, never the wall clock, and every
topic of a frame carries the same stamp (also used as the bag's log time).
"""
import numpy as np
from rclpy.serialization import serialize_message

from msg_conversions.camera_info import intrinsics_to_camera_info
from msg_conversions.clouds import features_to_cloud, labels_to_cloud, make_features, make_labels
from msg_conversions.image import numpy_to_image
from msg_conversions.poses import poses_to_msg
from msg_conversions.stamps import make_header
from ms_ros.bagio.writer import BagWriter
from ms_ros.synth.scene import NO_OBJECT

FRAME_RATE = 30
START_NS = 1_700_000_000 * 1_000_000_000
FRAME_ID = 'camera_optical_frame'

IMAGE_TOPIC = '/camera/image_raw'
CAMERA_INFO_TOPIC = '/camera/camera_info'
MASK_TOPIC = '/ground_truth/mask'
POSES_TOPIC = '/ground_truth/poses'
FEATURES_TOPIC = '/features'
LABELS_TOPIC = '/ground_truth/labels'


# Decimals the true poses are written with: machines whose numpy picks other SIMD kernels
# (AVX2 only, as on this AMD EPYC, against AVX-512) compute them a few units in the last place
# apart (1e-19), and the same seed must give the same bag, byte for byte.
POSE_DECIMALS = 12


def _true_poses(scene, k):
    """scene.poses(k) rounded to POSE_DECIMALS, so that bags do not depend on the machine."""
    R, x = scene.poses(k)
    return np.round(R, POSE_DECIMALS), np.round(x, POSE_DECIMALS)


def frame_stamp_ns(k):
    """Stamp of frame k: START_NS + k / 30 s, in integer nanoseconds."""
    return START_NS + (int(k) * 1_000_000_000) // FRAME_RATE


def _custom_data(scene, frames, kind, extra=None):
    data = {
        'ms_ros.scene': scene.name, 'ms_ros.seed': str(scene.seed), 'ms_ros.kind': kind,
        'ms_ros.frames': str(frames), 'ms_ros.camera_model': scene.camera.model,
        'ms_ros.objects': ','.join(b.name for b in scene.bodies),
        'ms_ros.frame_rate': str(FRAME_RATE),
    }
    data.update(extra or {})
    return data


def _camera_info(scene, header):
    cam = scene.camera
    return intrinsics_to_camera_info(cam.K, D=np.zeros(5), width=cam.width, height=cam.height,
                                     distortion_model='plumb_bob', header=header)


def write_image_bag(scene, out, frames, progress=None, custom_data=None, zstd_level=None):
    """Images, camera info, true id masks and true poses of `frames` frames -> bag at out."""
    with BagWriter(out, compression_level=zstd_level) as bag:
        for key, value in _custom_data(scene, frames, 'images', custom_data).items():
            bag.set_custom_data(key, value)
        image_t = bag.add_topic(IMAGE_TOPIC, 'sensor_msgs/msg/Image')
        info_t = bag.add_topic(CAMERA_INFO_TOPIC, 'sensor_msgs/msg/CameraInfo')
        mask_t = bag.add_topic(MASK_TOPIC, 'sensor_msgs/msg/Image')
        poses_t = bag.add_topic(POSES_TOPIC, 'geometry_msgs/msg/PoseArray')
        for k in range(frames):
            stamp = frame_stamp_ns(k)
            header = make_header(stamp, FRAME_ID)
            img, mask = scene.render(k)
            R, x = _true_poses(scene, k)
            image = numpy_to_image(img, scene.encoding, header)
            bag.write(image_t, stamp, serialize_message(image))
            bag.write(info_t, stamp, serialize_message(_camera_info(scene, header)))
            bag.write(mask_t, stamp, serialize_message(numpy_to_image(mask, 'mono8', header)))
            bag.write(poses_t, stamp, serialize_message(poses_to_msg(R, x, header)))
            if progress:
                progress(k + 1, frames)


class FeatureTracks:
    """Ideal tracker on a scene: surface points, visible or not, under fresh ids when re-acquired.

    A track ends when its point is hidden (back face, occluded, out of view) and, with
    probability drop_rate per frame, at random, as a real tracker loses features.
    """

    def __init__(self, scene, rng, points_per_body=300, drop_rate=0.01, sigma_range=(0.3, 0.8)):
        self.scene = scene
        self.rng = rng
        self.drop_rate = drop_rate
        self.sigma_range = sigma_range
        body_of, face_of, pts = [], [], []
        for k, body in enumerate(scene.bodies):
            if body.transparent:
                pts.append(body.points)
                body_of += [k] * len(body.points)
                face_of += [-1] * len(body.points)
                continue
            areas = np.array([f.area for f in body.faces])
            counts = rng.multinomial(points_per_body, areas / areas.sum())
            for j, (face, n) in enumerate(zip(body.faces, counts)):
                s = rng.uniform(-1, 1, size=(n, 2))
                pts.append(face.center + s[:, :1] * face.u + s[:, 1:] * face.v)
                body_of += [k] * n
                face_of += [j] * n
        self.points = np.concatenate(pts)
        self.body_of = np.array(body_of)
        self.face_of = np.array(face_of)
        self.ids = np.full(len(self.points), -1, np.int64)
        self.sigma = np.zeros(len(self.points))
        self.next_id = 0

    def _true_uv_visible(self, t):
        sc, cam = self.scene, self.scene.camera
        R, x = sc.poses(t)
        _, mask = sc.render(t, image=False)
        uv = np.zeros((len(self.points), 2))
        visible = np.zeros(len(self.points), bool)
        for k, body in enumerate(sc.bodies):
            sel = self.body_of == k
            P = self.points[sel] @ R[k].T + x[k]
            uv[sel] = cam.project(P, x[k][2])
            ok = P[:, 2] > 0.05 if cam.model == 'pinhole' else np.ones(len(P), bool)
            if not body.transparent:
                faces_ok = np.array([sc.face_visible(f, R[k], x[k]) for f in body.faces])
                ok &= faces_ok[self.face_of[sel]]
            visible[sel] = ok
        iu, iv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        visible &= (iu >= 0) & (iu < cam.width) & (iv >= 0) & (iv < cam.height)
        idx = np.flatnonzero(visible)
        solid = np.array([not sc.bodies[k].transparent for k in self.body_of[idx]], bool)
        # Occlusion: a solid body's point counts only where the mask shows that body.
        hidden = solid & (mask[iv[idx], iu[idx]] != self.body_of[idx])
        visible[idx[hidden]] = False
        return uv, visible

    def step(self, t):
        """Frame t -> (ids, observed uv (N,2), sigma, true labels), sorted by id."""
        uv, visible = self._true_uv_visible(t)
        dropped = self.rng.random(len(self.points)) < self.drop_rate
        self.ids[~visible | dropped] = -1
        new = visible & (self.ids < 0)
        self.ids[new] = self.next_id + np.arange(int(new.sum()))
        self.next_id += int(new.sum())
        self.sigma[new] = self.rng.uniform(*self.sigma_range, size=int(new.sum()))
        idx = np.flatnonzero(visible)
        idx = idx[np.argsort(self.ids[idx], kind='stable')]
        noise = self.rng.normal(size=(len(idx), 2)) * self.sigma[idx, None]
        return self.ids[idx], uv[idx] + noise, self.sigma[idx], self.body_of[idx]


def write_feature_bag(scene, out, frames, progress=None, custom_data=None, drop_rate=0.01,
                      points_per_body=300, zstd_level=None):
    """/features (noisy, coming and going), /ground_truth/labels and poses, camera info -> bag."""
    rng = np.random.default_rng([scene.seed, 0xFEA7])
    tracks = FeatureTracks(scene, rng, points_per_body=points_per_body, drop_rate=drop_rate)
    extra = {'ms_ros.feature_drop_rate': str(drop_rate)}
    extra.update(custom_data or {})
    with BagWriter(out, compression_level=zstd_level) as bag:
        for key, value in _custom_data(scene, frames, 'features', extra).items():
            bag.set_custom_data(key, value)
        feat_t = bag.add_topic(FEATURES_TOPIC, 'sensor_msgs/msg/PointCloud2')
        labels_t = bag.add_topic(LABELS_TOPIC, 'sensor_msgs/msg/PointCloud2')
        poses_t = bag.add_topic(POSES_TOPIC, 'geometry_msgs/msg/PoseArray')
        info_t = bag.add_topic(CAMERA_INFO_TOPIC, 'sensor_msgs/msg/CameraInfo')
        for k in range(frames):
            stamp = frame_stamp_ns(k)
            header = make_header(stamp, FRAME_ID)
            ids, uv, sigma, labels = tracks.step(k)
            R, x = _true_poses(scene, k)
            bag.write(feat_t, stamp, serialize_message(
                features_to_cloud(make_features(ids, uv, sigma), header)))
            bag.write(labels_t, stamp, serialize_message(
                labels_to_cloud(make_labels(ids, uv, labels), header)))
            bag.write(poses_t, stamp, serialize_message(poses_to_msg(R, x, header)))
            bag.write(info_t, stamp, serialize_message(_camera_info(scene, header)))
            if progress:
                progress(k + 1, frames)


__all__ = ['write_image_bag', 'write_feature_bag', 'frame_stamp_ns', 'FeatureTracks', 'NO_OBJECT',
           'START_NS', 'FRAME_RATE']
