"""Soak: a bundled image bag looped at real time through tracker_node and segmentation_node for N minutes.

    python bench/soak.py [--minutes 30] [--bag bags/two_bodies] [--sample 10] [--continuous]

One process, one rclpy Context, one executor: a looping player publishes the bag's image messages
(raw CDR, at the bag's own rate) to the tracker, whose features go to the segmenter; the labels are
counted per loop. By default every loop replays the bag's own stamps, so time jumps back at each
loop (a looped bag: both nodes must restart their tracks and window by themselves); --continuous
shifts the stamps so that the stream runs on. Every --sample seconds one JSON line goes to stdout:
resident memory of this process and of its children (the segmenter's fit process), open file
descriptors, OS and Python threads, the segmenter's queue and drop counters; at the end one summary
line (start/end/max RSS, fds, threads, labels per loop, latency percentiles).
"""
import argparse
import array
import json
import os
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# Outside the 100..199 range the tests draw from (conftest), so a soak never hears a test.
os.environ.setdefault('ROS_DOMAIN_ID', '217')
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def _status(pid='self'):
    """{'VmRSS': kB, 'Threads': n} from /proc/<pid>/status."""
    out = {}
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            key, _, value = line.partition(':')
            if key in ('VmRSS', 'Threads'):
                out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def _children(pid):
    """Pids whose parent is pid (the fit process of the segmenter)."""
    kids = []
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text()
        except OSError:
            continue
        # The command may hold spaces and parentheses: the fields start after the last ')'.
        if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
            kids.append(int(d.name))
    return kids


def sample_process():
    """Resident memory (MB), fds and threads of this process and of its children."""
    me = _status()
    kids = _children(os.getpid())
    kid_rss = sum(_status(k).get('VmRSS', 0) for k in kids)
    return {'rss_mb': me.get('VmRSS', 0) / 1024.0, 'children_rss_mb': kid_rss / 1024.0,
            'children': len(kids), 'fds': len(os.listdir('/proc/self/fd')),
            'os_threads': me.get('Threads', 0), 'py_threads': threading.active_count()}


def load_frames(bag, topic=None):
    """[(stamp_ns, cdr bytes)] of the bag's image topic, and the topic's message type."""
    from rclpy.serialization import deserialize_message, serialize_message
    from ms_ros.bagio.reader import open_bag
    from ms_ros.nodes.bag_player import message_class
    with open_bag(bag) as reader:
        name, msgtype = reader.image_topic(topic)
        cls = message_class(msgtype)
        frames = []
        for _, _, _, raw in reader.messages(topics={name}):
            msg = deserialize_message(raw, cls)
            frames.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg))
    # Re-serialise once: publishing bytes skips per-message serialisation in the loop.
    return [(s, m, serialize_message(m)) for s, m in frames], cls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=30.0)
    ap.add_argument('--bag', default=str(REPO / 'bags' / 'two_bodies'))
    ap.add_argument('--rate', type=float, default=30.0, help='frames per second (the bags are 30 Hz)')
    ap.add_argument('--sample', type=float, default=10.0, help='seconds between samples')
    ap.add_argument('--continuous', action='store_true', help='shift stamps so time never jumps back')
    ap.add_argument('--out', help='also write the samples and summary as JSON to this file')
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2

    from msg_conversions.stamps import ns_to_stamp, stamp_to_ns
    from rclpy.serialization import serialize_message
    from ms_ros.nodes.common import qos_profile
    from ms_ros.nodes.segmentation_node import SegmentationNode
    from ms_ros.nodes.tracker_node import TrackerNode

    frames, cls = load_frames(args.bag)
    period_ns = int(np.median(np.diff([s for s, _, _ in frames])))
    span_ns = frames[-1][0] - frames[0][0] + period_ns

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    tracker = TrackerNode(context=ctx, parameter_overrides=[
        Parameter('image_qos', value='reliable'), Parameter('image_queue_depth', value=5)])
    segmenter = SegmentationNode(context=ctx)
    probe = Node('soak_probe', context=ctx)
    image_pub = probe.create_publisher(cls, '/camera/image_raw', qos_profile('reliable', 5))
    # 4 bytes a latency: a list of Python floats would itself grow ~40 kB a minute, the size
    # of what this soak looks for.
    sent, latencies, per_loop = {}, array.array('f'), {}
    state = {'loop': 0, 'k': 0, 'labels': 0}

    def on_labels(msg):
        stamp = stamp_to_ns(msg.header.stamp)
        t = sent.pop(stamp, None)
        if t is not None:
            latencies.append((time.monotonic() - t) * 1e3)
        state['labels'] += 1
        per_loop[state['loop']] = per_loop.get(state['loop'], 0) + 1
    probe.create_subscription(PointCloud2, '/segmentation/labels', on_labels, qos_profile('reliable', 50))

    def publish_next():
        k = state['k']
        if k == len(frames):
            state['k'], k = 0, 0
            state['loop'] += 1
        stamp, msg, raw = frames[k]
        if args.continuous:
            stamp += state['loop'] * span_ns
            msg.header.stamp = ns_to_stamp(stamp)
            raw = serialize_message(msg)
        sent[stamp] = time.monotonic()
        if len(sent) > 1000:          # unanswered frames (window filling) must not pile up here
            for s in sorted(sent)[:500]:
                sent.pop(s)
        image_pub.publish(raw)
        state['k'] += 1
    probe.create_timer(1.0 / args.rate, publish_next)

    executor = SingleThreadedExecutor(context=ctx)
    for node in (tracker, segmenter, probe):
        executor.add_node(node)
    out = open(args.out, 'w') if args.out else None

    def emit(record):
        line = json.dumps(record)
        print(line, flush=True)
        if out:
            out.write(line + '\n')
            out.flush()

    # Settle discovery and the fit process before the first sample.
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.05)
    t0 = time.monotonic()
    samples = []
    next_sample = t0
    stop = t0 + 60.0 * args.minutes
    try:
        while time.monotonic() < stop and ctx.ok():
            executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            if now >= next_sample:
                next_sample += args.sample
                s = sample_process()
                dropped = segmenter.segmenter.dropped
                s.update({'t_s': round(now - t0, 1), 'loop': state['loop'], 'labels': state['labels'],
                          'frames_in': segmenter._frames_in, 'queue': len(segmenter.queue),
                          'queue_dropped': segmenter.queue.dropped, 'window_resets': dropped['reset'],
                          'tracker_frames': tracker.frames, 'tracker_dropped': tracker.dropped,
                          'internal_errors': segmenter.problems.counts['internal_error'],
                          'segmenter_errors': segmenter.segmenter.segmenter_errors})
                samples.append(s)
                emit({'sample': s})
    finally:
        for node in (probe, segmenter, tracker):
            node.destroy_node()
        ctx.try_shutdown()
    first, last = samples[0], samples[-1]
    loops = [per_loop.get(i, 0) for i in range(state['loop'])]   # complete loops only
    lat = np.asarray(latencies, dtype=float) if len(latencies) else np.full(1, np.nan)
    summary = {
        'minutes': args.minutes, 'bag': args.bag, 'loops': state['loop'], 'continuous': args.continuous,
        'frames_sent': state['loop'] * len(frames) + state['k'], 'labels': state['labels'],
        'labels_per_loop_min': min(loops) if loops else None,
        'labels_per_loop_max': max(loops) if loops else None,
        'latency_ms': {'p50': float(np.percentile(lat, 50)), 'p99': float(np.percentile(lat, 99)),
                       'max': float(lat.max())},
        'rss_mb': {'start': first['rss_mb'], 'end': last['rss_mb'],
                   'max': max(x['rss_mb'] for x in samples)},
        'children_rss_mb': {'start': first['children_rss_mb'], 'end': last['children_rss_mb']},
        'fds': {'start': first['fds'], 'end': last['fds'], 'max': max(x['fds'] for x in samples)},
        'os_threads': {'start': first['os_threads'], 'end': last['os_threads'],
                       'max': max(x['os_threads'] for x in samples)},
        'py_threads': {'start': first['py_threads'], 'end': last['py_threads']},
        'queue_max': max(x['queue'] for x in samples), 'queue_dropped': last['queue_dropped'],
        'window_resets': last['window_resets'], 'internal_errors': last['internal_errors'],
    }
    emit({'summary': summary})
    if out:
        out.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
