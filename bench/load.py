"""Load: 2,000 features at 30 Hz into segmentation_node for N minutes; latency, queue and drops.

    python bench/load.py [--minutes 5] [--features 2000] [--rate 30] [--bodies 2] [--json OUT]

In one process: the node under test with its default parameters (background fits in a child
process) and a feeder node publishing /features from a timer, the rigid-body trajectories of
ms_ros.synth.rigid_trajectories played forwards and backwards (so the motion never jumps), with 1 %
of the tracks replaced by new ids every frame as a tracker does. Every second the node's drop-oldest
queue is sampled; labels are matched to their frame by stamp for the feature -> labels latency.
Prints one JSON summary: frames published / received / labelled, frames dropped (queue, and never
answered), queue depth (max, last), latency p50/p95/p99/max, resident memory start/end.
"""
import argparse
import json
import os
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# Outside the 100..199 range the tests draw from (conftest), and not the soak's 217.
os.environ.setdefault('ROS_DOMAIN_ID', '218')
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402


def _rss_mb(pid='self'):
    try:
        for line in open(f'/proc/{pid}/status'):
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


class Feeder:
    """Frames of N features: rigid-body trajectories ping-ponged in time, 1 % id churn per frame."""

    def __init__(self, n_features, bodies, churn=0.01, period_frames=300, seed=0):
        from ms_ros.synth.rigid_trajectories import random_rigid_trajectories
        sizes = [n_features // bodies + (k < n_features % bodies) for k in range(bodies)]
        self.X, self.truth = random_rigid_trajectories(
            n_points=tuple(sizes), F=period_frames, noise=0.5, seed=seed, max_angle_deg=120.0,
            max_shift_px=200.0)
        self.n = self.X.shape[1]
        self.ids = np.arange(self.n, dtype=np.int64)
        self.next_id = self.n
        self.churn = churn
        self.rng = np.random.default_rng(seed + 1)
        self.k = 0

    def next(self):
        F = self.X.shape[0]
        phase = self.k % (2 * F - 2)
        f = phase if phase < F else 2 * F - 2 - phase
        self.k += 1
        dead = np.flatnonzero(self.rng.random(self.n) < self.churn)
        self.ids[dead] = np.arange(self.next_id, self.next_id + dead.size)
        self.next_id += dead.size
        return self.ids.copy(), self.X[f]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=5.0)
    ap.add_argument('--features', type=int, default=2000)
    ap.add_argument('--rate', type=float, default=30.0, help='frames per second')
    ap.add_argument('--bodies', type=int, default=2)
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='segmentation_node parameter override (YAML value), repeatable')
    ap.add_argument('--json', metavar='OUT', help='also write the summary to this file')
    args = ap.parse_args(argv)

    import yaml
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2

    from msg_conversions.clouds import features_to_cloud, make_features
    from msg_conversions.stamps import make_header, stamp_to_ns
    from ms_ros.nodes.common import qos_profile
    from ms_ros.nodes.segmentation_node import SegmentationNode

    overrides = []
    for item in args.param:
        name, _, value = item.partition('=')
        overrides.append(Parameter(name, value=yaml.safe_load(value)))
    feeder = Feeder(args.features, args.bodies)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = SegmentationNode(context=ctx, parameter_overrides=overrides)
    io = Node('load_feeder', context=ctx)
    pub = io.create_publisher(PointCloud2, '/features', qos_profile('reliable', 10))
    sent, latencies = {}, []
    counts = {'published': 0, 'labels': 0, 'label_points': 0}

    def on_labels(msg):
        t = sent.pop(stamp_to_ns(msg.header.stamp), None)
        if t is not None:
            latencies.append((time.monotonic() - t) * 1e3)
        counts['labels'] += 1
        counts['label_points'] += msg.width
    io.create_subscription(PointCloud2, '/segmentation/labels', on_labels, qos_profile('reliable', 50))
    t_stamp0 = 1_700_000_000 * 10**9
    period_ns = int(round(1e9 / args.rate))

    def publish():
        ids, uv = feeder.next()
        stamp = t_stamp0 + counts['published'] * period_ns
        msg = features_to_cloud(make_features(ids, uv, np.full(ids.size, 0.5, np.float32)),
                                make_header(stamp, 'camera'))
        sent[stamp] = time.monotonic()
        pub.publish(msg)
        counts['published'] += 1

    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(io)
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    timer = io.create_timer(1.0 / args.rate, publish)
    rss0 = _rss_mb()
    t0 = time.monotonic()
    stop = t0 + 60.0 * args.minutes
    queue_samples, next_sample = [], t0 + 1.0
    try:
        while time.monotonic() < stop:
            executor.spin_once(timeout_sec=0.01)
            if time.monotonic() >= next_sample:
                next_sample += 1.0
                queue_samples.append(len(node.queue))
        # The tail: frames already queued get their labels.
        io.destroy_timer(timer)
        tail = time.monotonic() + 5.0
        while time.monotonic() < tail and node.frames_done < node._frames_in:
            executor.spin_once(timeout_sec=0.01)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        wall = time.monotonic() - t0
        stats = dict(node._last_stats)
        frames_in, frames_done = node._frames_in, node.frames_done
        queue_dropped = node.queue.dropped
        dropped = node.segmenter.dropped
        errors = node.segmenter.segmenter_errors
        internal = node.problems.counts['internal_error']
        rss1 = _rss_mb()
    finally:
        node.destroy_node()
        io.destroy_node()
        ctx.try_shutdown()
    lat = np.asarray(latencies) if latencies else np.full(1, np.nan)
    # Samples after the first ten seconds: the window fills and the fit process warms up first.
    steady = queue_samples[10:] or queue_samples
    half = len(steady) // 2
    summary = {
        'minutes': args.minutes, 'features': args.features, 'rate_hz': args.rate, 'seconds': round(wall, 1),
        'published': counts['published'], 'received': frames_in, 'processed': frames_done,
        'labelled': counts['labels'], 'mean_points_per_label_msg': counts['label_points'] / max(counts['labels'], 1),
        'dropped_dds': counts['published'] - frames_in, 'dropped_queue': queue_dropped,
        'unanswered': counts['published'] - counts['labels'],
        'queue_max': max(queue_samples) if queue_samples else None,
        'queue_mean_first_half': float(np.mean(steady[:half])) if half else None,
        'queue_mean_second_half': float(np.mean(steady[half:])) if steady else None,
        'queue_capacity': node.queue.maxsize,
        'latency_ms': {'p50': float(np.percentile(lat, 50)), 'p95': float(np.percentile(lat, 95)),
                       'p99': float(np.percentile(lat, 99)), 'max': float(lat.max())},
        'last_segment_ms': 1e3 * stats.get('segment_seconds', 0.0), 'last_rank': stats.get('rank'),
        'last_objects': stats.get('n_objects'), 'window_dropped': dropped, 'segmenter_errors': errors,
        'internal_errors': internal, 'rss_mb': {'start': rss0, 'end': rss1},
    }
    line = json.dumps(summary)
    print(line, flush=True)
    if args.json:
        with open(args.json, 'w') as f:
            f.write(line + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
