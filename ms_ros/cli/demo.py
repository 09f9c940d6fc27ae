"""ms-demo, the first thing to run: the bundled two-body bag through the nodes, scored and drawn.

    ms-demo [BAG] [--out DIR] [--window F]

The bag goes through tracker_node and segmentation_node exactly as ms-replay plays it (real
rclpy, real DDS, the bag's clock); the recording lands in DIR/<bag>_replay. ms-demo then
reads the recording back, scores every object against the ground truth in the bag, prints a
short table and draws the pictures of ms_ros.cli.figures into DIR.
"""
import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

EXIT_BAD_INPUT = 2
DEFAULT_BAG = 'two_bodies'
# The window of the pictures: as long as the segmentation node's default window.
WINDOW_FRAMES = 30
# Lag of the relative-rotation error, as in ms-replay's pose score: the node's window.
POSE_LAG = 30
N_SHOWN_FRAMES = 4

LABELS = '/segmentation/labels'
POSES = '/segmentation/poses'
FEATURES = '/features'
TRUE_POSES = '/ground_truth/poses'
TRUE_MASK = '/ground_truth/mask'
TRUE_LABELS = '/ground_truth/labels'
IMAGE_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')

PICTURES = {
    'frames': ('demo_frames.png', "4 frames, features in their object's colour, wrong ones ringed"),
    'sim': ('demo_shape_interaction.png', '|Q| unsorted vs greedy-sorted, and the sim affinity'),
    'energy': ('demo_energy_profile.png', 'energy profile ε* of the sorted order, the blocks'),
    'tracks': ('demo_tracks.png', 'feature tracks of the window, coloured by object'),
    'rotation': ('demo_rotation.png', 'estimated vs true rotation of each object over the window'),
}


class DemoError(Exception):
    """Bad situation for the user (missing bag, unusable recording): one line, exit status 2."""


@dataclass
class Recording:
    """What the demo needs of a replay recording, keyed by frame stamp (int ns)."""
    labels: dict = field(default_factory=dict)       # stamp -> LABEL_DTYPE array
    features: dict = field(default_factory=dict)     # stamp -> FEATURE_DTYPE array
    est_poses: dict = field(default_factory=dict)    # stamp -> {object id: R (3, 3)}
    true_poses: dict = field(default_factory=dict)   # stamp -> (K, 3, 3)
    truth: dict = field(default_factory=dict)        # stamp -> (N,) true object of each label
    images: dict = field(default_factory=dict)       # stamp -> grey (H, W) uint8, shown frames only
    frame_stamps: list = field(default_factory=list)  # every frame of the image / feature stream


def bundled_bag(name=DEFAULT_BAG):
    """Path of a bundled bag: ./bags, the source tree of this package, or share/ms_ros/bags."""
    here = Path(__file__).resolve().parents[2]
    share = Path(sys.prefix) / 'share' / 'ms_ros' / 'bags'
    for root in (Path.cwd() / 'bags', here / 'bags', share):
        if (root / name / 'metadata.yaml').is_file():
            return root / name
    return Path('bags') / name


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f'{self.prog}: error: {message}\n')


def parse_args(argv=None):
    p = _Parser(prog='ms-demo', description='Replay a bundled bag through the tracker and '
                'segmentation nodes, print how well each object was segmented, draw pictures.')
    p.add_argument('bag', metavar='BAG', nargs='?',
                   help=f'bag to replay (default: the bundled bags/{DEFAULT_BAG})')
    p.add_argument('--out', default='out',
                   help='folder for the recording and pictures (default out/)')
    p.add_argument('--domain-id', type=int, metavar='N',
                   help='ROS domain of the replay (default: ROS_DOMAIN_ID)')
    p.add_argument('--window', type=int, default=WINDOW_FRAMES,
                   help=f'frames of the window drawn in the pictures (default {WINDOW_FRAMES})')
    args = p.parse_args(argv)
    if args.window < 3:
        p.error('--window must be at least 3 frames')
    return args


# -- reading the recording back ---------------------------------------------------------------

def _stamp(msg):
    from msg_conversions.stamps import stamp_to_ns
    return stamp_to_ns(msg.header.stamp)


def _grey(msg, msgtype):
    from msg_conversions.image import compressed_to_numpy, image_to_numpy, to_gray8
    if msgtype.endswith('CompressedImage'):
        arr, encoding = compressed_to_numpy(msg)
    else:
        arr, encoding = image_to_numpy(msg), msg.encoding
    return to_gray8(arr, encoding)


def read_recording(path, frame_topic, shown=N_SHOWN_FRAMES):
    """Recording of a replay, read with rosbags AnyReader and msg_conversions (two passes).

    The first pass takes the small topics; the second decodes truth masks for labelled frames
    and keeps the images of the few frames that are drawn.
    """
    from rosbags.highlevel import AnyReader

    from msg_conversions.clouds import cloud_to_features, cloud_to_labels
    from msg_conversions.image import image_to_numpy
    from msg_conversions.poses import msg_to_poses
    from ms_ros.core.replay_scoring import truth_from_labels, truth_from_mask

    rec = Recording()
    true_labels = {}
    with AnyReader([Path(path)]) as bag:
        small = [c for c in bag.connections
                 if c.topic in (LABELS, POSES, FEATURES, TRUE_POSES, TRUE_LABELS)]
        for conn, _, raw in bag.messages(connections=small):
            msg = bag.deserialize(raw, conn.msgtype)
            stamp = _stamp(msg)
            if conn.topic == LABELS:
                rec.labels[stamp] = cloud_to_labels(msg)
            elif conn.topic == FEATURES:
                rec.features[stamp] = cloud_to_features(msg)
            elif conn.topic == TRUE_LABELS:
                true_labels[stamp] = cloud_to_labels(msg)
            else:
                rotations = msg_to_poses(msg)[0]
                if conn.topic == TRUE_POSES:
                    rec.true_poses[stamp] = rotations
                else:
                    rec.est_poses[stamp] = rotations
        if not rec.labels:
            raise DemoError(f'{path}: the segmentation node published no labels; nothing to show')
        # Poses belong to the object ids of their labels message, in ascending order (DESIGN.md).
        for stamp, R in list(rec.est_poses.items()):
            lab = rec.labels.get(stamp)
            ids = np.unique(lab['label'][lab['label'] >= 0]) if lab is not None else []
            rec.est_poses[stamp] = dict(zip(map(int, ids), R)) if len(ids) == len(R) else {}
        for stamp, gt in true_labels.items():
            if stamp in rec.labels:
                rec.truth[stamp] = truth_from_labels(rec.labels[stamp]['id'], gt['id'], gt['label'])

        labelled = sorted(rec.labels)
        picks = np.unique(np.linspace(0, len(labelled) - 1, shown).round().astype(int))
        show = {labelled[i] for i in picks}
        images = any(c.topic == frame_topic and c.msgtype in IMAGE_TYPES for c in bag.connections)
        big = [c for c in bag.connections
               if c.topic == TRUE_MASK or (images and c.topic == frame_topic)]
        # An empty connection list would mean every topic to rosbags.
        for conn, _, raw in bag.messages(connections=big) if big else ():
            msg = bag.deserialize(raw, conn.msgtype)
            stamp = _stamp(msg)
            if conn.topic == TRUE_MASK:
                if stamp in rec.labels:
                    lab = rec.labels[stamp]
                    rec.truth[stamp] = truth_from_mask(lab['u'], lab['v'], image_to_numpy(msg))
            else:
                rec.frame_stamps.append(stamp)
                if stamp in show:
                    rec.images[stamp] = _grey(msg, conn.msgtype)
        if not images:
            rec.frame_stamps = sorted(rec.features)
    rec.frame_stamps = sorted(set(rec.frame_stamps))
    return rec


# -- scores per object ------------------------------------------------------------------------

def wrong_features(pred, truth):
    """(N,) bool: a feature with known truth whose label maps to another object (or is -1)."""
    from ms_ros.core.metrics import best_label_mapping
    pred = np.asarray(pred, dtype=np.int64)
    truth = np.asarray(truth, dtype=np.int64)
    keep = truth >= 0
    mapping = best_label_mapping(pred[keep], truth[keep])
    mapped = np.array([mapping.get(int(p), -2) for p in pred], dtype=np.int64)
    return keep & (mapped != truth), mapping


def per_object_scores(rec, lag=POSE_LAG):
    """Rows per true object: output id, features, misclassification, pose error, id switches.

    The same definitions as ms-replay's summary (ms_ros.core.replay_scoring.score_replay),
    broken down by true object: a feature counts as wrong when its label is not the one
    matched to its true object in that frame (best one-to-one matching); the rotation
    error is replay_scoring.pose_track_errors: the median geodesic error of the published
    relative rotation R_t R_{t-lag}^T (or the longest lag >= 10 a short track has).
    """
    from ms_ros.core.replay_scoring import MIN_POSE_LAG, ReplayFrame, pose_track_errors
    rows = {}
    frames = []
    for stamp in sorted(rec.truth):
        truth = rec.truth[stamp]
        pred = rec.labels[stamp]['label']
        if not np.any(truth >= 0):
            continue
        frames.append(ReplayFrame(stamp, pred, truth, rec.est_poses.get(stamp, {}),
                                  rec.true_poses.get(stamp)))
        wrong, mapping = wrong_features(pred, truth)
        matched = {t: p for p, t in mapping.items()}
        for t in np.unique(truth[truth >= 0]).tolist():
            row = rows.setdefault(t, {'true': t, 'counts': [], 'wrong': 0, 'n': 0, 'ids': []})
            on = truth == t
            row['counts'].append(int(on.sum()))
            row['n'] += int(on.sum())
            row['wrong'] += int((wrong & on).sum())
            p = matched.get(t)
            if p is not None:
                row['ids'].append(p)
    pose = pose_track_errors(frames, lag, min(lag, MIN_POSE_LAG))
    out = []
    for t, row in sorted(rows.items()):
        ids = row['ids']
        rot = [e for track in pose.get(t, []) for e in track['errors']]
        out.append({
            'true': t,
            'id': int(np.bincount(ids).argmax()) if ids else -1,
            'features': int(np.median(row['counts'])),
            'misclassification': row['wrong'] / row['n'] if row['n'] else None,
            'rotation_error_deg': float(np.median(rot)) if rot else None,
            'id_switches': int(sum(a != b for a, b in zip(ids[:-1], ids[1:]))),
            'frames': len(row['counts']),
        })
    return out


def identity_rotations(est_poses):
    """(published rotations, how many of them are exactly the identity) of {stamp: {id: R}}."""
    R = [r for poses in (est_poses or {}).values() for r in poses.values()]
    if not R:
        return 0, 0
    return len(R), int(np.sum(np.all(np.abs(np.stack(R) - np.eye(3)) < 1e-9, axis=(1, 2))))


# -- the window of the pictures ---------------------------------------------------------------

def window_trajectories(rec, F=WINDOW_FRAMES):
    """Trajectories (stamps (F,), ids (N,), X (F, N, 2), sigma (N,)) of the last F labelled frames.

    Only trajectories observed in all of them: the measurement matrix W of Costeira-Kanade, eq. 1.
    """
    last = max(rec.labels)
    stamps = [s for s in sorted(rec.features) if s <= last][-F:]
    if len(stamps) < 3:
        raise DemoError('fewer than 3 recorded /features frames: no window to draw')
    ids = np.unique(np.concatenate([rec.features[s]['id'] for s in stamps]))
    X = np.full((len(stamps), ids.size, 2), np.nan)
    S = np.full((len(stamps), ids.size), np.nan)
    for f, s in enumerate(stamps):
        a = rec.features[s]
        j = np.searchsorted(ids, a['id'])
        X[f, j, 0], X[f, j, 1], S[f, j] = a['u'], a['v'], a['sigma']
    full = np.isfinite(X).all(axis=(0, 2))
    sigma = np.nanmedian(S[:, full], axis=0) if full.any() else np.zeros(0)
    return np.asarray(stamps), ids[full], X[:, full], sigma


def lookup(table_ids, values, ids):
    """values[k] of table_ids[k] == ids[i] for every i, -1 where an id is not in the table."""
    table_ids = np.asarray(table_ids)
    ids = np.asarray(ids)
    out = np.full(ids.size, -1, dtype=np.int64)
    if table_ids.size == 0:
        return out
    order = np.argsort(table_ids, kind='stable')
    pos = np.clip(np.searchsorted(table_ids[order], ids), 0, order.size - 1)
    hit = table_ids[order][pos] == ids
    out[hit] = np.asarray(values)[order][pos[hit]]
    return out


def node_labels(rec, stamp, ids):
    """Labels the segmentation node gave these feature ids at stamp (-1 where it gave none)."""
    lab = rec.labels.get(stamp)
    if lab is None:
        return np.full(np.size(ids), -1, dtype=np.int64)
    return lookup(lab['id'], lab['label'], ids)


def window_truth(rec, stamp, ids):
    """True object of window tracks at stamp (-1 unknown), or None without ground truth."""
    truth = rec.truth.get(stamp)
    if truth is None:
        return None
    return lookup(rec.labels[stamp]['id'], truth, ids)


@dataclass
class WindowRotation:
    """Rotation of one output object over the window, estimated and true (angles in degrees)."""
    object_id: int
    estimated: np.ndarray            # (F,) angle of R_f R_0^T from the object's tracks
    true: np.ndarray = None          # (F,) the same from /ground_truth/poses
    true_id: int = None
    name: str = ''
    degenerate: str = 'general'
    error_deg: float = None          # error of the whole-window rotation R_F R_0^T


def window_rotations(rec, stamps, ids, X, labels, sigma=1.0, camera='weak-perspective', names=()):
    """Rotation since the window start of every output object: factorization vs ground truth.

    Shape and motion of the object's tracks by ms_ros.core.shape_motion (C-K section 2.2) with
    the tracker's sigma; the angle does not depend on the depth mirror of an affine camera.
    """
    from ms_ros.core.replay_scoring import relative_rotation_error_deg, rotation_angle_deg
    from ms_ros.core.shape_motion import recover_shape_and_motion
    tr = window_truth(rec, stamps[-1], ids)
    true_R = [rec.true_poses.get(s) for s in stamps]
    out = []
    for obj in np.unique(labels[labels >= 0]).tolist():
        members = labels == obj
        if members.sum() < 4:
            continue
        sig = sigma[members] if np.ndim(sigma) else sigma
        motion = recover_shape_and_motion(X[:, members], camera=camera, sigma=sig)
        R = motion.rotations
        rot = WindowRotation(obj, rotation_angle_deg(R @ np.swapaxes(R[:1], -1, -2)),
                             degenerate=motion.degenerate)
        # Its true object: the majority truth of its tracks at the newest frame.
        t = tr[members & (tr >= 0)] if tr is not None else np.zeros(0, int)
        if t.size:
            rot.true_id = int(np.bincount(t).argmax())
            rot.name = names[rot.true_id] if rot.true_id < len(names) else ''
            if all(r is not None and rot.true_id < len(r) for r in true_R):
                Rt = np.stack([r[rot.true_id] for r in true_R])
                rot.true = rotation_angle_deg(Rt @ np.swapaxes(Rt[:1], -1, -2))
                rot.error_deg = float(relative_rotation_error_deg(R[0], R[-1], Rt[0], Rt[-1]))
        out.append(rot)
    return out


def make_pictures(rec, out_dir, window=WINDOW_FRAMES, camera='weak-perspective', names=()):
    """Draw every picture into out_dir.

    Returns ({key: path}, [notes on what was not drawn], [WindowRotation of each object]).
    """
    paths, notes, rotations = {}, [], []
    # Pictures of an earlier run must not pass for this one's.
    for name, _ in PICTURES.values():
        (out_dir / name).unlink(missing_ok=True)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return {}, ['no pictures: matplotlib is not installed (pip install matplotlib)'], []
    steps = [('frames', _draw_frames), ('window', _draw_window)]
    for what, draw in steps:
        try:
            drawn, rots = draw(rec, out_dir, window, camera, names)
            paths.update(drawn)
            rotations += rots
        except (DemoError, ValueError, ArithmeticError, np.linalg.LinAlgError) as err:
            # A picture that cannot be drawn is a note, not the end of the demo.
            notes.append(f'no {what} pictures: {" ".join(str(err).split())}')
    order = list(PICTURES)
    return dict(sorted(paths.items(), key=lambda kv: order.index(kv[0]))), notes, rotations


def _draw_frames(rec, out_dir, window, camera, names=()):
    from ms_ros.cli import figures
    t0 = rec.frame_stamps[0] if rec.frame_stamps else min(rec.labels)
    index = {s: i for i, s in enumerate(rec.frame_stamps)}
    views = []
    for stamp in sorted(rec.images):
        lab = rec.labels[stamp]
        truth = rec.truth.get(stamp)
        wrong = (wrong_features(lab['label'], truth)[0] if truth is not None
                 else np.zeros(len(lab), dtype=bool))
        views.append(figures.FrameView(
            rec.images[stamp], lab['u'], lab['v'], lab['label'], wrong,
            f'frame {index.get(stamp, "?")} ({(stamp - t0) * 1e-9:.2f} s)'))
    if not views:
        return {}, []
    return {'frames': figures.frames_figure(
        out_dir / PICTURES['frames'][0], views,
        'Segmentation node output (colour = object id; red ring = wrong by ground truth)')}, []


def _draw_window(rec, out_dir, window, camera, names=()):
    """Tracks, shape interaction matrices, energy profile and rotations of the last window."""
    from ms_ros.cli import figures
    from ms_ros.core.factorization import CosteiraKanadeSegmenter
    from ms_ros.core.registry import make_segmenter

    paths = {}
    stamps, ids, X, sigma = window_trajectories(rec, window)
    span = f'(last {len(stamps)} frames, {(stamps[-1] - stamps[0]) * 1e-9:.2f} s)'
    labels = node_labels(rec, stamps[-1], ids)
    paths['tracks'] = figures.trajectories_figure(
        out_dir / PICTURES['tracks'][0], X, labels, rec.images.get(stamps[-1]),
        title='Tracks by segmentation-node label')
    if ids.size < 8:
        raise DemoError(f'only {ids.size} tracks span the whole window')
    sim = make_segmenter('sim').fit(X, sigma)
    # Costeira-Kanade told the number of objects sim found: its own rank test decides the rest.
    n = sim.n_objects_ if sim.n_objects_ >= 2 else None
    ck = CosteiraKanadeSegmenter(n_objects=n, sigma=float(np.median(sigma)) or 1.0).fit(X)
    truth = window_truth(rec, stamps[-1], ids)
    if truth is not None:
        # Truth drawn in the colour of the output id matched to it, as in every other picture.
        from ms_ros.core.metrics import best_label_mapping
        to_output = {t: p for p, t in best_label_mapping(labels, truth).items()}
        truth = np.array([to_output.get(int(t), -1) for t in truth], dtype=np.int64)
    paths['sim'] = figures.shape_interaction_figure(
        out_dir / PICTURES['sim'][0], ck.Q_, ck.order_, ck.block_bounds_,
        sim.affinity_, sim.labels_, truth=truth, window_note=span)
    paths['energy'] = figures.energy_profile_figure(
        out_dir / PICTURES['energy'][0], ck.energy_profile_, ck.block_bounds_, ck.rank_,
        truth_sorted=None if truth is None else truth[ck.order_])
    rotations = window_rotations(rec, stamps, ids, X, labels, sigma, camera, names)
    series = {}
    for r in rotations:
        note = {'general': '', 'planar': 'planar'}.get(
            r.degenerate, f'{r.degenerate}: rotation undetermined')
        series[r.object_id] = (r.estimated, r.true, note, r.name)
    if series:
        paths['rotation'] = figures.rotation_figure(
            out_dir / PICTURES['rotation'][0], (stamps - stamps[0]) * 1e-9, series,
            title=f'Rotation since the window start {span}:\n'
                  "factorization of each object's tracks vs ground truth")
    return paths, rotations


# -- output -----------------------------------------------------------------------------------

def bag_custom_data(bag):
    """custom_data of a rosbag2 directory's metadata.yaml (ms-synth's scene facts); {} if none."""
    try:
        import yaml
        meta = yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())
        return dict(meta['rosbag2_bagfile_information'].get('custom_data') or {})
    except (OSError, KeyError, TypeError, AttributeError, ValueError):
        return {}


def _object_names(custom):
    return [n.strip() for n in str(custom.get('ms_ros.objects', '')).split(',') if n.strip()]


def _camera(custom):
    """Affine camera for shape and motion: the bag's model when it is one, else weak perspective."""
    model = custom.get('ms_ros.camera_model', '')
    return model if model in ('orthographic', 'weak-perspective') else 'weak-perspective'


def _pct(x):
    return '   -' if x is None else f'{100 * x:5.1f} %'


def _deg(x):
    return '   -' if x is None else f'{x:5.1f}°'


def _show(path):
    """A path relative to the working directory when it lies below it."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def format_report(bag, res, rows, custom, paths, notes, seconds, rec_poses=None):
    """The text ms-demo prints: what ran, the table per object, where everything is."""
    names = _object_names(custom)
    scene = f"scene {custom['ms_ros.scene']}, " if custom.get('ms_ros.scene') else ''
    images = res.get('frame_topic') != FEATURES
    nodes = 'tracker_node -> segmentation_node' if images else 'segmentation_node'
    lines = [f"ms-demo: {_show(bag)} ({scene}{res['frames']} frames) -> {nodes}",
             f"  real rclpy and DDS on the bag's clock: {res['seconds']:.1f} s, "
             f"{res['fps']:.1f} frames/s"]
    lat = res.get('latency_ms') or {}
    if lat.get('p50') is not None:
        lines[-1] += (f", latency {'image' if images else 'features'} -> labels "
                      f"p50 {lat['p50']:.0f} ms, p99 {lat['p99']:.0f} ms")
    lines.append('')
    if rows:
        lines.append(f"  {'object':<12}{'id':>4}{'features':>10}{'wrong':>9}{'rot. error':>12}"
                     f"{'(window)':>10}{'id switches':>13}")
        for r in rows:
            name = names[r['true']] if r['true'] < len(names) else 'object'
            oid = str(r['id']) if r['id'] >= 0 else '-'
            label = f"{name} ({r['true']})"
            lines.append(f"  {label:<12}{oid:>4}{r['features']:>10}"
                         f"{_pct(r['misclassification']):>9}{_deg(r['rotation_error_deg']):>12}"
                         f"{_deg(r.get('window_rotation_error_deg')):>10}{r['id_switches']:>13}")
        pose = res.get('pose_error_deg') or {}
        lines.append(f"  {'all':<12}{'':>4}{sum(r['features'] for r in rows):>10}"
                     f"{_pct(res.get('misclassification')):>9}{_deg(pose.get('median')):>12}"
                     f"{'':>10}{res.get('id_switches', 0):>13}")
        lines += ['  id: its object id in /segmentation/labels; features: per frame (median);',
                  f"  wrong: labelled as another object, over {res.get('frames_scored', 0)} "
                  'labelled frames;',
                  f'  rot. error: median error of the published relative rotation over {POSE_LAG} frames',
                  '  (R_t R_t-lag^T against the truth; the longest lag >= 10 for shorter tracks);',
                  "  (window): error of the rotation over the last window, by factorization "
                  "of the object's tracks."]
        n_poses, n_identity = identity_rotations(rec_poses)
        if n_poses and n_identity > n_poses // 2:
            lines.append(f'  note: {n_identity} of {n_poses} published rotations are the identity '
                         '(rotation not determined):')
            lines.append('  their rot. error is the true motion itself.')
    else:
        lines.append('  no ground truth in the bag: nothing to score')
    rec = Path(res['out'])
    mcaps = sorted(rec.glob('*.mcap'))
    lines += ['', f'Recording: {_show(rec)}/  (rosbag2, mcap)',
              f"  Foxglove Studio: Open local file -> {_show(mcaps[0] if mcaps else rec)}",
              '  Python (.venv/bin/python):',
              '    from pathlib import Path',
              '    from rosbags.highlevel import AnyReader',
              '    from msg_conversions.clouds import cloud_to_labels',
              f"    with AnyReader([Path('{_show(rec)}')]) as bag:",
              f"        conns = [c for c in bag.connections if c.topic == '{LABELS}']",
              '        for conn, t, raw in bag.messages(connections=conns):',
              '            labels = cloud_to_labels(bag.deserialize(raw, conn.msgtype))',
              "            # labels['id'], labels['u'], labels['v'], labels['label']"]
    if paths:
        lines += ['', 'Pictures:']
        width = max(len(_show(p)) for p in paths.values())
        for key, path in paths.items():
            lines.append(f'  {_show(path):<{width}}  {PICTURES[key][1]}')
    for note in notes:
        lines.append(f'  note: {note}')
    lines.append(f'Done in {seconds:.0f} s.')
    return '\n'.join(lines)


def run(args):
    """Replay, score, draw; returns (report text, replay result, rows, picture paths)."""
    from ms_ros.bagio.reader import BagError
    from ms_ros.cli import replay

    t_start = time.monotonic()
    bag = Path(args.bag) if args.bag else bundled_bag()
    if not bag.exists():
        hint = '' if args.bag else ' (run from the repository root, or give BAG)'
        raise DemoError(f'{bag}: bag not found{hint}')
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DemoError(f'{out_dir}: cannot create the output folder: {err.strerror}') from None
    stem = bag.name if bag.is_dir() else bag.stem
    try:
        domain = [] if args.domain_id is None else ['--domain-id', str(args.domain_id)]
        res = replay.run(replay.parse_args([str(bag), '--out', str(out_dir / f'{stem}_replay'),
                                            '--pose-lag', str(POSE_LAG), *domain]))
    except (replay.InputError, BagError) as err:
        raise DemoError(str(err)) from None
    if res.get('bag_error'):
        print(f"ms-demo: warning: partial replay: {res['bag_error']}", file=sys.stderr)
    rec = read_recording(res['out'], res['frame_topic'])
    rows = per_object_scores(rec) if rec.truth else []
    custom = bag_custom_data(bag)
    paths, notes, rotations = make_pictures(rec, out_dir, args.window, _camera(custom),
                                            _object_names(custom))
    window_error = {r.true_id: r.error_deg for r in rotations if r.error_deg is not None}
    for row in rows:
        row['window_rotation_error_deg'] = window_error.get(row['true'])
    text = format_report(bag, res, rows, custom, paths, notes, time.monotonic() - t_start,
                         rec.est_poses)
    return text, res, rows, paths


def main(argv=None):
    args = parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        text, _, _, _ = run(args)
    except DemoError as err:
        print(f'ms-demo: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
