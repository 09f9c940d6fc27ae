"""ms-replay: play a bag through the tracker and segmentation nodes, record, and score.

    ms-replay BAG [--out OUT] [--params YAML] [--rate R] [--image-topic T] [--json]

Player, tracker, segmenter and recorder run in this one process, the tracker on
an executor thread of its own and the rest on rclpy's EventsExecutor, talking
over real DDS, on the bag's clock (/clock from the player, use_sim_time for the
rest).
"""
import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

# numpy and the nodes are imported where used: main() first starts the segmenter's fit
# process, whose imports then overlap with this process's own.

EXIT_BAD_INPUT = 2
OUTPUT_TOPICS = {
    '/features': 'sensor_msgs/msg/PointCloud2',
    '/segmentation/labels': 'sensor_msgs/msg/PointCloud2',
    '/segmentation/poses': 'geometry_msgs/msg/PoseArray',
    '/segmentation/objects': 'visualization_msgs/msg/MarkerArray',
    '/segmentation/image': 'sensor_msgs/msg/Image',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
LABELS_TOPIC = '/segmentation/labels'
POSES_TOPIC = '/segmentation/poses'
FEATURES_TOPIC = '/features'
# What score_recording reads: the pipeline's answers and the bag's ground truth.
SCORE_TOPICS = (LABELS_TOPIC, POSES_TOPIC, '/ground_truth/mask', '/ground_truth/labels',
                '/ground_truth/poses')
# Wall-clock limits: discovery on a loaded machine, and the tail after the last frame.
CONNECT_TIMEOUT_S = 10.0
DRAIN_TIMEOUT_S = 3.0
ACK_TIMEOUT_S = 10.0  # one frame through tracker and segmenter, on a very busy machine
SETTLE_S = 0.5


class InputError(Exception):
    """Bad command-line input; one line for the user, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line and exit status 2, as for every bad input (DESIGN.md).
        self.exit(EXIT_BAD_INPUT, f'{self.prog}: error: {message}\n')


def parse_args(argv=None):
    p = _Parser(
        prog='ms-replay', description='Play a bag through the tracker and segmentation nodes, '
        'record their outputs and score them against the ground truth in the bag.')
    p.add_argument('bag', metavar='BAG', help='rosbag2 directory (mcap or sqlite3), .mcap or ROS 1 .bag')
    p.add_argument('--out', help='output rosbag2 (mcap) directory (default: BAG_replay next to BAG)')
    p.add_argument('--params', metavar='YAML', help='ROS parameter file for the nodes')
    p.add_argument('--rate', type=float, default=0.0,
                   help='1 = real time, 0 = as fast as the nodes keep up (default 0)')
    p.add_argument('--image-topic', metavar='T', help='image topic (default: found by type)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--domain-id', type=int, metavar='N',
                   help='ROS domain of the replay (default: ROS_DOMAIN_ID); another id keeps it '
                   'apart from a live robot or a second replay on this host')
    # Lag of the relative-rotation pose score: the node's default window (DESIGN.md acceptance).
    p.add_argument('--pose-lag', type=int, default=30, help=argparse.SUPPRESS)
    # Frames ahead of the pipeline at --rate 0 (default: 2 for an image bag, where the tracker
    # then works on the next frame while the segmenter labels this one, 10-15 % faster than 1;
    # 1 for a feature bag, where a second frame would only wait in the segmenter's queue).
    p.add_argument('--max-in-flight', type=int, help=argparse.SUPPRESS)
    # rclpy's executor for all but the tracker, for comparisons (events:
    # rclpy.experimental.EventsExecutor).
    p.add_argument('--executor', choices=('events', 'single'), default='events',
                   help=argparse.SUPPRESS)
    # The tracking half alone (benchmarks, or a bag for another segmenter).
    p.add_argument('--no-segmenter', action='store_true', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not (args.rate >= 0 and math.isfinite(args.rate)):
        p.error(f'--rate must be >= 0, not {args.rate}')
    if not 1 <= (args.max_in_flight or 1) <= 100 or args.pose_lag < 1:
        p.error('--max-in-flight must be in 1..100 and --pose-lag >= 1')
    return args


def default_out(bag):
    bag = Path(bag).resolve()
    stem = bag.name if bag.is_dir() else bag.stem
    return bag.parent / f'{stem}_replay'


def _prepare_out(out, explicit):
    out = Path(out)
    if out.exists():
        # Replace only what looks like an earlier recording, never arbitrary user files.
        is_bag = out.is_dir() and (out / 'metadata.yaml').exists() and all(
            f.suffix in ('.mcap', '.yaml') for f in out.iterdir())
        if not is_bag:
            raise InputError(f'{out}: exists and is not a rosbag2 recording; choose another --out')
        shutil.rmtree(out)
    if not out.parent.is_dir():
        raise InputError(f'{out}: parent directory does not exist')
    return out


def _check_params(path):
    import yaml
    p = Path(path)
    if not p.is_file():
        raise InputError(f'{p}: parameter file not found')
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        raise InputError(f'{p}: not valid YAML: {" ".join(str(err).split())}') from None
    if not isinstance(data, dict) or not all(
            isinstance(v, dict) and 'ros__parameters' in v for v in data.values()):
        raise InputError(f'{p}: not a ROS parameter file (node_name: {{ros__parameters: ...}})')
    return data


def _sets_parameter(params, name):
    """Whether a parameter file's contents (from _check_params) set `name` for any node."""
    return any(name in (v.get('ros__parameters') or {}) for v in params.values())


def bag_camera_model(bag):
    """The segmenter's camera_model for the camera a synthetic bag records in its metadata
    (ms_ros.camera_model, written by ms-synth), or None: a pinhole scene is 'perspective'.
    """
    import yaml
    meta = Path(bag) / 'metadata.yaml' if Path(bag).is_dir() else Path(bag).with_name('metadata.yaml')
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        model = (info.get('custom_data') or {}).get('ms_ros.camera_model')
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return None
    return {'pinhole': 'perspective'}.get(model, model) if model in (
        'orthographic', 'weak-perspective', 'pinhole') else None


class Progress:
    """A one-line progress bar on stderr (only when it is a terminal)."""

    def __init__(self, total, enabled):
        self.total = max(int(total), 1)
        self.enabled = enabled
        self.t0 = time.monotonic()
        self._last = 0.0

    def update(self, done, force=False):
        now = time.monotonic()
        if not self.enabled or (now - self._last < 0.1 and not force):
            return
        self._last = now
        rate = done / max(now - self.t0, 1e-9)
        left = (self.total - done) / rate if rate > 0 else float('nan')
        n = int(30 * min(done / self.total, 1.0))
        sys.stderr.write(f'\r[{"#" * n}{"." * (30 - n)}] {done}/{self.total} frames '
                         f'{rate:5.1f} fps  {left:4.0f} s left ')
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write('\n')


def _wait_connected(executor, nodes, deadline):
    """Spin until every publisher of these nodes matches every subscription the graph knows of."""
    def connected():
        for node in nodes:
            for pub in node.publishers:
                if pub.topic_name in ('/rosout', '/parameter_events', '/clock'):
                    continue
                if pub.get_subscription_count() < node.count_subscribers(pub.topic_name):
                    return False
        return True
    while time.monotonic() < deadline:
        if connected():
            return True
        executor.spin_once(timeout_sec=0.01)
    return connected()


def _events_executor(context):
    """rclpy.experimental.EventsExecutor, without its faulthandler.enable() (fails on a captured stderr).

    Ready entities come as events, handled in C++: no wait set rebuilt in Python for each
    callback, which on two busy cores was about a tenth of the replay's CPU time.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation
    executor = rclpy_implementation.EventsExecutor(context)
    context.on_shutdown(executor.wake)  # as the rclpy.experimental wrapper does
    return executor


def _spin_in_thread(context, node):
    """A SingleThreadedExecutor spinning node in a daemon thread; the executor, to shut down.

    The tracker has one of its own: on the EventsExecutor with the others, at real time with the
    segmenter running, its images were held back 100-600 ms at a time, 2-5 times a bag, while
    the player's timer ran on (and it lost the frames beyond its queue): occlusion images seed
    237, 65-80 of 90 frames tracked and 5-12 % wrong in 4 runs of 4; 90 of 90, 1.2 % on its
    own thread. (All of them on one SingleThreadedExecutor cured that too, but feature bags
    then lagged: three-bodies features 238, p50 96-172 ms and an object 17-20 deg off in 2
    runs of 3, against 30-66 ms.) KLT's OpenCV calls let go of the GIL.
    """
    import threading

    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, name=f'spin {node.get_name()}', daemon=True).start()
    return executor


def _report_finished_frames(segmenter, player, executor):
    """Acknowledge each frame to the player once the segmenter's worker has processed it.

    The worker runs in its own thread; executor.create_task (thread-safe, in both executors)
    hands the stamps to the executor thread.
    """
    import collections
    done = collections.deque()
    process = segmenter.process

    def process_and_report(stamp, *rest):
        try:
            return process(stamp, *rest)
        finally:
            done.append(stamp)
            executor.create_task(deliver)

    def deliver():
        while done:
            player.acknowledge(done.popleft())
    segmenter.process = process_and_report


def run(args):
    """Replay; returns the result dict (raises InputError / BagError for bad input)."""
    from ms_ros.bagio.reader import BagError, open_bag
    params = _check_params(args.params) if args.params else {}
    # The camera the bag says it was made with, unless the user's parameters choose.
    args.bag_camera = None if _sets_parameter(params, 'camera_model') else bag_camera_model(args.bag)
    reader = open_bag(args.bag)
    try:
        from ms_ros.nodes.bag_player import frame_topic
        frame, frame_type = frame_topic(reader, args.image_topic)
        n_frames = reader.topics[frame].count
        if n_frames == 0:
            raise BagError(f'{reader.path}: topic {frame} has no messages')
        out = _prepare_out(args.out or default_out(args.bag), bool(args.out))
        return _replay(args, reader, frame, frame_type, n_frames, out)
    finally:
        reader.close()


def _replay(args, reader, frame, frame_type, n_frames, out):
    # What the scores need is kept as it is recorded: no second reading of the bag.
    recorded = {t: [] for t in SCORE_TOPICS}
    result = _run_nodes(args, reader, frame, frame_type, n_frames, out, recorded)
    result.update(score_messages(recorded, args.pose_lag))
    return result


def _run_nodes(args, reader, frame, frame_type, n_frames, out, recorded=None):
    """Player, tracker, segmenter and recorder on one executor; returns the run's result dict."""
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from ms_ros.nodes.bag_player import BagPlayer
    from ms_ros.nodes.bag_recorder import BagRecorder
    from ms_ros.nodes.tracker_node import TrackerNode
    SegmentationNode = None
    if not args.no_segmenter:
        try:
            from ms_ros.nodes.segmentation_node import SegmentationNode
        except ImportError:
            pass

    t_start = time.monotonic()
    context = rclpy.Context()
    ros_args = ['--ros-args', '--params-file', args.params] if args.params else []
    domain = {} if args.domain_id is None else {'domain_id': args.domain_id}
    rclpy.init(args=['ms-replay', *ros_args], context=context, **domain)
    nodes = []
    try:
        executor = (_events_executor(context) if args.executor == 'events'
                    else SingleThreadedExecutor(context=context))
    except BaseException:
        context.try_shutdown()
        raise

    side_executors = []

    def make(factory, **kwargs):
        # No parameter services inside ms-replay: six fewer entities per node in every wait set.
        try:
            node = factory(context=context, start_parameter_services=False, **kwargs)
        except (ValueError, ParameterException) as err:
            # A node refusing its parameters (wrong type, out of range) is bad user input.
            where = f'{args.params}: ' if args.params else ''
            raise InputError(f'{where}{" ".join(str(err).split())}') from None
        nodes.append(node)
        return node

    try:
        sim = [Parameter('use_sim_time', value=True)]
        images = frame_type != 'sensor_msgs/msg/PointCloud2'
        # Outputs of the pipeline are not replayed from the bag, they are recomputed.
        outputs = set(OUTPUT_TOPICS) - ({FEATURES_TOPIC} if not images else set())
        segmenting = SegmentationNode is not None
        # With a segmenter, its worker reports each finished frame (labelled or, while the window
        # fills, not) straight to the player; without one, the tracker's features answer.
        main_acks = [FEATURES_TOPIC] if images and not segmenting else []
        player = make(BagPlayer, reader=reader, direct_ack=segmenting, parameter_overrides=[
            Parameter('rate', value=float(args.rate)),
            Parameter('topics', value=[t for t in reader.topics if t not in outputs]),
            Parameter('image_topic', value=frame), Parameter('autostart', value=False),
            Parameter('ack_topics', value=main_acks or ['']),
            Parameter('ack_timeout', value=ACK_TIMEOUT_S),
            Parameter('max_in_flight', value=args.max_in_flight or (2 if images else 1))])
        tracker = None
        if images:
            tracker = make(TrackerNode, parameter_overrides=sim + [
                Parameter('image_topic', value=frame),
                Parameter('compressed', value=frame_type.endswith('CompressedImage')),
                Parameter('image_qos', value='reliable'),
                Parameter('image_queue_depth', value=10)])
        camera = getattr(args, 'bag_camera', None) if segmenting else None
        if segmenting:
            seg_params = sim + ([Parameter('camera_model', value=camera)] if camera else [])
            _report_finished_frames(make(SegmentationNode, parameter_overrides=seg_params), player,
                                    executor)
        recorder = make(BagRecorder, parameter_overrides=sim + [
            Parameter('output', value=str(out)), Parameter('discovery_period', value=3600.0),
            # Fastest zstd: the recording must not slow the pipeline down.
            Parameter('compression_level', value=1)])
        for topic, msgtype in OUTPUT_TOPICS.items():
            if topic in outputs:
                recorder.add_topic(topic, msgtype)
        qos = {t: info.qos or None for t, info in reader.topics.items()}
        # Inputs go straight from the player into the recording (byte-identical, no second copy
        # over DDS); outputs arrive through the recorder's subscriptions.
        player.on_published = lambda t, ty, ts, raw: recorder.record(t, ty, ts, raw, qos[t])
        if recorded is not None:
            recorder.on_recorded = lambda t, raw: recorded[t].append(raw) if t in recorded else None
        for node in nodes:
            if node is not tracker:
                executor.add_node(node)
        if tracker is not None:
            side_executors.append(_spin_in_thread(context, tracker))
        return _play(args, context, executor, nodes, player, recorder, frame, n_frames,
                     LABELS_TOPIC if segmenting else FEATURES_TOPIC,
                     segmenting or images, t_start) | {'segmenter': segmenting,
                                                       'camera_model_from_bag': camera}
    finally:
        for ex in [executor] + side_executors:
            try:
                ex.shutdown(timeout_sec=1.0)
            except Exception:  # shutting down: a failing shutdown must not hide the result
                pass
        for node in nodes:
            try:
                node.destroy_node()
            except Exception:  # shutting down: a failing destroy must not hide the result
                pass
        context.try_shutdown()


def _play(args, context, executor, nodes, player, recorder, frame, n_frames, answer_topic,
          answered_by_pipeline, t_start):
    """Spin until the bag is played and the last answers are in; the run's result dict."""
    import numpy as np
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from msg_conversions.stamps import stamp_to_ns

    published, answered = {}, {}

    def on_frame(stamp, wall):
        published.setdefault(stamp, wall)

    def on_message(topic, raw, _):
        if topic == answer_topic:
            stamp = stamp_to_ns(deserialize_message(raw, PointCloud2).header.stamp)
            answered.setdefault(stamp, time.monotonic())
    player.on_frame = on_frame
    recorder.on_message = on_message

    if not _wait_connected(executor, nodes, time.monotonic() + CONNECT_TIMEOUT_S):
        print('ms-replay: warning: not every topic connected; starting anyway', file=sys.stderr)
    progress = Progress(n_frames, sys.stderr.isatty() and not args.json)
    player.start()
    while not player.done and context.ok():
        executor.spin_once(timeout_sec=0.05)
        progress.update(player.frames)
    # Let the last frames' outputs arrive: while the pipeline still works on acknowledged
    # frames (rate 0) up to the acknowledgement timeout, then briefly for DDS delivery.
    last = max(published) if published and answered_by_pipeline else None
    deadline = time.monotonic() + (ACK_TIMEOUT_S if args.rate == 0 else DRAIN_TIMEOUT_S)
    settled = None
    while context.ok() and last is not None and last not in answered:
        now = time.monotonic()
        if args.rate == 0 and not player.pending_frames:
            settled = settled or now
            if now - settled > SETTLE_S:
                break  # every frame was processed; the last simply produced no labels
        if now > deadline:
            break
        executor.spin_once(timeout_sec=0.02)
    for _ in range(5):
        executor.spin_once(timeout_sec=0.01)
    progress.update(player.frames, force=True)
    progress.close()
    recorder.close()
    wall = time.monotonic() - t_start
    lat = [(answered[s] - published[s]) * 1e3 for s in published if s in answered]
    result = {
        'bag': str(args.bag), 'out': str(recorder.output), 'frames': int(player.frames),
        'frame_topic': frame,
        'seconds': wall, 'fps': player.frames / wall if wall > 0 else None,
        'latency_ms': {'p50': float(np.percentile(lat, 50)) if lat else None,
                       'p99': float(np.percentile(lat, 99)) if lat else None,
                       'answered': len(lat)},
        'ack_timeouts': int(player.ack_timeouts),
        'recorded': {t: c for t, c in recorder.counts.items() if c},
    }
    if player.error:
        result['bag_error'] = player.error
    return result


def score_recording(path, pose_lag=30):
    """Ground-truth scores of a replay recording (empty dict parts where the truth is missing)."""
    from ms_ros.bagio.reader import open_bag
    with open_bag(path) as r:
        present = [t for t in SCORE_TOPICS if t in r.topics]
        messages = {t: [] for t in present}
        if _scorable(present):
            for topic, _, _, raw in r.messages(topics=set(present)):
                messages[topic].append(raw)
    return score_messages(messages, pose_lag)


def _scorable(topics):
    return LABELS_TOPIC in topics and any(
        t.startswith('/ground_truth/m') or t == '/ground_truth/labels' for t in topics)


def score_messages(messages, pose_lag=30):
    """score_recording of {topic: [CDR bytes in recording order]} (the SCORE_TOPICS a replay recorded)."""
    import numpy as np
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import Image, PointCloud2

    from msg_conversions.clouds import cloud_to_labels
    from msg_conversions.image import image_to_numpy
    from msg_conversions.poses import msg_to_poses
    from msg_conversions.stamps import stamp_to_ns
    from ms_ros.core.replay_scoring import (
        ReplayFrame, score_replay, truth_from_labels, truth_from_mask)

    classes = {LABELS_TOPIC: PointCloud2, POSES_TOPIC: PoseArray,
               '/ground_truth/mask': Image, '/ground_truth/labels': PointCloud2,
               '/ground_truth/poses': PoseArray}
    data = {t: {} for t in classes}
    if not _scorable([t for t in SCORE_TOPICS if messages.get(t)]):
        return {'misclassification': None}
    for topic in SCORE_TOPICS:
        for raw in messages.get(topic, ()):
            msg = deserialize_message(raw, classes[topic])
            data[topic][stamp_to_ns(msg.header.stamp)] = msg
    frames = []
    for stamp in sorted(data[LABELS_TOPIC]):
        labels = cloud_to_labels(data[LABELS_TOPIC][stamp])
        if stamp in data['/ground_truth/mask']:
            truth = truth_from_mask(labels['u'], labels['v'],
                                    image_to_numpy(data['/ground_truth/mask'][stamp]))
        elif stamp in data['/ground_truth/labels']:
            gt = cloud_to_labels(data['/ground_truth/labels'][stamp])
            truth = truth_from_labels(labels['id'], gt['id'], gt['label'])
        else:
            continue
        est = {}
        if stamp in data[POSES_TOPIC]:
            R, _ = msg_to_poses(data[POSES_TOPIC][stamp])
            ids = np.unique(labels['label'][labels['label'] >= 0])
            # One pose per object id of the labels message, in ascending id order (DESIGN.md).
            if len(ids) == len(R):
                est = dict(zip(ids.tolist(), R))
        true_R = None
        if stamp in data['/ground_truth/poses']:
            true_R, _ = msg_to_poses(data['/ground_truth/poses'][stamp])
        frames.append(ReplayFrame(stamp, labels['label'], truth, est, true_R))
    scores = score_replay(frames, pose_lag=pose_lag)
    scores['misclassification_per_frame'] = [e for _, e in scores['misclassification_per_frame']]
    return scores


def _summary(res):
    lines = [f"ms-replay: {res['frames']} frames of {res['frame_topic']} in {res['seconds']:.2f} s "
             f"({res['fps']:.1f} frames/s) -> {res['out']}"]
    lat = res['latency_ms']
    if lat['p50'] is not None:
        lines.append(f"  latency {'image' if res['frame_topic'] != FEATURES_TOPIC else 'features'}"
                     f" -> {'labels' if res['segmenter'] else 'features'}: "
                     f"p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms")
    if not res['segmenter']:
        lines.append('  no segmentation node: tracker only')
    lines.append('  recorded: ' + ', '.join(f'{t} {c}' for t, c in sorted(res['recorded'].items())))
    if res.get('misclassification') is not None:
        pe = res['pose_error_deg']
        lines.append(f"  misclassification: mean {100 * res['misclassification']:.2f} %, median "
                     f"{100 * res['misclassification_median']:.2f} % over {res['frames_scored']} "
                     f"frames; object-id switches {res['id_switches']}")
        if pe['n']:
            lines.append(f"  pose error (relative rotation over {pe['lag']} frames): median "
                         f"{pe['median']:.2f} deg, p90 {pe['p90']:.2f} deg, max {pe['max']:.2f} deg")
            lines.append('    per object: ' + ', '.join(
                f"{o['true']} (id {'/'.join(map(str, o['ids']))}, {o['lag']} frames) {o['median']:.2f} deg"
                for o in pe['per_object']))
    elif res['segmenter']:
        lines.append('  no ground truth in the bag to score against')
    if res['ack_timeouts']:
        lines.append(f"  warning: {res['ack_timeouts']} frames were not acknowledged in time")
    if res.get('bag_error'):
        lines.append(f"  warning: partial replay: {res['bag_error']}")
    return '\n'.join(lines)


def main(argv=None):
    code = _main(argv)
    if argv is None:
        # Run as the ms-replay program: the bag is closed and the result printed, so skip
        # the interpreter's teardown of rclpy, DDS and numpy (0.15-0.25 s of every replay).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _main(argv):
    args = parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if not args.no_segmenter and Path(args.bag).exists():
        from ms_ros.core import segmenter_process
        segmenter_process.prestart()
    # The recorder's message definitions, loaded while this thread waits (for DDS, the fit
    # process): about 0.1 s less before the first frame is recorded.
    from ms_ros.bagio.writer import preload_typestore
    preload_typestore()
    from ms_ros.bagio.reader import BagError
    try:
        res = run(args)
    except (InputError, BagError) as err:
        print(f'ms-replay: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
    if args.json:
        print(json.dumps(res))
    else:
        print(_summary(res))
    return 0


if __name__ == '__main__':
    sys.exit(main())
