"""bag_recorder: subscribe raw to a list of topics and write them to a rosbag2 mcap directory."""
import sys
import threading

import rclpy
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ms_ros.bagio.writer import BagWriter, normalise_msgtype
from ms_ros.nodes.bag_player import message_class
from ms_ros.nodes.common import run_node

# Deep reliable queues: the recorder must not lose a message while the writer compresses a chunk.
RECORD_DEPTH = 1000
_INFINITE_NS = 9223372036854775807


def _duration_dict(duration):
    ns = duration.nanoseconds or _INFINITE_NS  # rosbag2 records "unset" as infinite
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_to_dict(qos):
    """rclpy QoSProfile -> rosbag2 offered_qos_profiles entry (what BagWriter.add_topic takes)."""
    return {'history': int(qos.history), 'depth': int(qos.depth),
            'reliability': int(qos.reliability), 'durability': int(qos.durability),
            'liveliness': int(qos.liveliness) or 1,
            'deadline': _duration_dict(qos.deadline), 'lifespan': _duration_dict(qos.lifespan),
            'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions)}


class BagRecorder(Node):
    """Records `topics` (types and QoS found on the graph, or given to add_topic) to `output`."""

    def __init__(self, node_name='bag_recorder', **kwargs):
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        self.declare_parameter('output', '', d(description='rosbag2 directory to create'))
        self.declare_parameter('topics', [''], d(description='topics to record'))
        self.declare_parameter('discovery_period', 0.2, d(
            description='seconds between looks at the graph for topics not yet subscribed'))
        out = self.get_parameter('output').value
        if not out:
            raise ValueError('bag_recorder: parameter "output" is not set')
        self.declare_parameter('compression', 'zstd', d(description='mcap chunks: zstd or none'))
        self.declare_parameter('compression_level', 0, d(
            description='zstd level 1..22 (0 = default 3; 1 is the fastest)',
            integer_range=[IntegerRange(from_value=0, to_value=22, step=1)]))
        compression = self.get_parameter('compression').value
        level = int(self.get_parameter('compression_level').value) or None
        if compression not in ('zstd', 'none'):
            raise ValueError(f'bag_recorder: compression must be zstd or none, not {compression!r}')
        # Bytes exactly as received: a recording must replay what was on the wire.
        self.writer = BagWriter(out, compression=None if compression == 'none' else 'zstd',
                                compression_level=level, canonical_cdr=False).open()
        self._lock = threading.Lock()
        self._handles = {}  # topic -> writer handle
        self._subs = {}
        self._types = {}  # topic -> (msgtype, offered QoS dicts) of subscribed topics
        self.counts = {}
        self.on_message = None  # f(topic, raw, receive_ns) for an in-process owner
        self.on_recorded = None  # f(topic, raw) after each message written to the bag
        self._wanted = [t for t in self.get_parameter('topics').value if t]
        self._closed = False
        self._latest = 0  # newest timestamp written
        self._timer = self.create_timer(float(self.get_parameter('discovery_period').value),
                                        self.discover)

    @property
    def output(self):
        return self.writer.path

    def _offered(self, topic):
        return [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]

    def add_topic(self, topic, msgtype, offered=None):
        """Subscribe to topic (raw) and add it to the bag; offered: rclpy QoSProfiles seen."""
        if topic in self._subs:
            return
        msgtype = normalise_msgtype(msgtype)
        offered = self._offered(topic) if offered is None else offered
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
        latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                        for q in offered)
        # Best effort only when some publisher offers nothing better (reliable would not match it).
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        # The bag gets the topic at its first message: only what was published is recorded.
        self._types[topic] = (msgtype, [qos_to_dict(q) for q in offered] or None)
        self._subs[topic] = self.create_subscription(
            message_class(msgtype), topic, lambda raw, t=topic: self._on_raw(t, raw), qos, raw=True)

    def _ensure_bag_topic(self, topic, msgtype, offered):
        if topic not in self._handles:
            with self._lock:
                self._handles[topic] = self.writer.add_topic(topic, msgtype, offered)
                self.counts[topic] = 0

    def discover(self):
        """Subscribe to every wanted topic that has appeared on the graph."""
        missing = [t for t in self._wanted if t not in self._subs]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            if types.get(topic):
                self.add_topic(topic, types[topic][0])

    def _on_raw(self, topic, raw):
        # Receive time on the node's clock (bag time under use_sim_time), never going backwards:
        # before the first /clock a sim-time clock reads 0.
        stamp = max(self.get_clock().now().nanoseconds, self._latest)
        self.record(topic, None, stamp, raw)
        if self.on_message is not None:
            self.on_message(topic, raw, stamp)

    def record(self, topic, msgtype, timestamp_ns, raw, offered=None):
        """Write one serialized message (ms-replay writes the bag's inputs directly this way).

        offered: QoS metadata for a new topic (rosbags Qos list or dicts; None = by type).
        """
        if self._closed:
            return
        if topic not in self._handles:
            if msgtype is None:
                msgtype, offered = self._types[topic]
            self._ensure_bag_topic(topic, msgtype, offered)
        with self._lock:
            self.writer.write(self._handles[topic], timestamp_ns, raw)
            self.counts[topic] += 1
            self._latest = max(self._latest, int(timestamp_ns))
        if self.on_recorded is not None:
            self.on_recorded(topic, raw)

    def close(self):
        """Finish the bag (metadata.yaml and the mcap summary); later messages are ignored."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self.writer.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(args=None):
    return run_node('bag_recorder', BagRecorder, args)


if __name__ == '__main__':
    sys.exit(main())
