"""bag_player: publish every topic of a bag as recorded (raw CDR bytes) with /clock from bag time.

rate > 0 plays at that multiple of real time. rate 0 plays frame by frame (a
frame: the messages up to and including the next image, or /features in a
feature bag) and keeps at most `max_in_flight` frames unanswered: a frame is
answered when every `ack_topics` topic (or, in process, acknowledge()) has
delivered its stamp or a newer one (the pipeline is first in, first out), so
the pipeline is never overrun and drops nothing. Without ack topics, rate 0
publishes as fast as it can.
"""
import importlib
import sys
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from msg_conversions.stamps import ns_to_stamp, stamp_to_ns
from ms_ros.bagio.reader import IMAGE_TYPES, BagError, open_bag
from ms_ros.nodes.common import run_node

# Deep enough that a reliable subscriber a few frames behind still gets everything.
PLAYBACK_DEPTH = 100
_FRAME_CLASSES = {'sensor_msgs/msg/Image': Image, 'sensor_msgs/msg/CompressedImage': CompressedImage,
                  'sensor_msgs/msg/PointCloud2': PointCloud2}
FEATURES_TOPIC = '/features'
DIRECT_ACK = '<acknowledge()>'
# A timer may wake this much before a message is due; it is sent then rather than waited for.
_EARLY_S = 0.0005


def frame_topic(reader, preferred=None):
    """(topic, msgtype) that paces playback: the image topic, else a recorded /features cloud."""
    info = reader.topics.get(preferred or FEATURES_TOPIC)
    if info is not None and info.msgtype == 'sensor_msgs/msg/PointCloud2' and (
            preferred or not any(t.msgtype in IMAGE_TYPES for t in reader.topics.values())):
        return info.name, info.msgtype
    return reader.image_topic(preferred)


def message_class(msgtype):
    """'pkg/msg/Name' -> the rclpy message class; ImportError/AttributeError if not installed."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def playback_qos(info):
    """Reliable (never drops, still matches best-effort subscribers); latched topics stay latched."""
    if info.latched:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PLAYBACK_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class BagPlayer(Node):
    """Plays a bag; `reader=` hands over an open BagReader (else parameter `bag` is opened)."""

    def __init__(self, node_name='bag_player', reader=None, direct_ack=False, **kwargs):
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        self.declare_parameter('bag', '', d(description='bag to play (rosbag2 dir, .mcap, .bag)'))
        self.declare_parameter('rate', 1.0, d(
            description='1 = real time; 0 = as fast as ack_topics acknowledge each frame',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1000.0)]))
        self.declare_parameter('topics', [''], d(description='topics to play ([""] = all)'))
        self.declare_parameter('image_topic', '', d(
            description='topic that paces frames ("" = the image topic found by type, else /features)'))
        self.declare_parameter('publish_clock', True, d(description='publish /clock from bag time'))
        self.declare_parameter('ack_topics', [''], d(
            description='rate 0: PointCloud2 topics that must echo each image stamp'))
        self.declare_parameter('warmup_ack_topics', [''], d(
            description='rate 0: enough until ack_topics first deliver (a filling window)'))
        self.declare_parameter('max_in_flight', 1, d(
            description='rate 0: frames published ahead of their acknowledgement',
            integer_range=[IntegerRange(from_value=1, to_value=100, step=1)]))
        self.declare_parameter('ack_timeout', 2.0, d(
            description='seconds to wait for an acknowledgement before moving on',
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=3600.0)]))
        self.declare_parameter('wait_for_subscribers', 0, d(
            description='start when every played topic has this many subscribers',
            integer_range=[IntegerRange(from_value=0, to_value=100, step=1)]))
        self.declare_parameter('start_timeout', 5.0, d(
            description='seconds to wait for subscribers before playing anyway',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)]))
        self.declare_parameter('autostart', True, d(description='start playing on its own'))
        gp = self.get_parameter
        self.rate = float(gp('rate').value)
        self.ack_timeout = float(gp('ack_timeout').value)
        self.max_in_flight = int(gp('max_in_flight').value)
        self.publish_clock = bool(gp('publish_clock').value)

        if reader is None:
            path = gp('bag').value
            if not path:
                raise BagError('bag_player: parameter "bag" is not set')
            reader = open_bag(path)
        self.reader = reader
        wanted = [t for t in gp('topics').value if t]
        self.frame_topic, frame_type = frame_topic(reader, gp('image_topic').value or None)
        self._frame_class = _FRAME_CLASSES[frame_type]
        self._pubs = {}
        for name, info in sorted(reader.topics.items()):
            if wanted and name not in wanted and name != self.frame_topic:
                continue
            try:
                cls = message_class(info.msgtype)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f'skipping {name}: message type {info.msgtype} '
                                          'is not installed')
                continue
            self._pubs[name] = self.create_publisher(cls, name, playback_qos(info))
        self._clock_pub = self.create_publisher(Clock, '/clock', 10) if self.publish_clock else None

        self._acks = {}  # topic -> newest stamp it delivered
        self._main_acks = [t for t in gp('ack_topics').value if t]
        self._warmup_acks = [t for t in gp('warmup_ack_topics').value
                             if t and t not in self._main_acks]
        self._warm = not self._warmup_acks  # True once a main ack topic has delivered
        self.ack_subscriptions = []
        if self.rate == 0:
            for topic in self._main_acks + self._warmup_acks:
                self._acks[topic] = -1
                self.ack_subscriptions.append(self.create_subscription(
                    PointCloud2, topic, lambda m, t=topic: self._on_ack(t, m), 100))
            if direct_ack:
                # An in-process owner calls acknowledge() when the pipeline has finished a frame.
                self._main_acks.append(DIRECT_ACK)
                self._acks[DIRECT_ACK] = -1
        self._messages = reader.messages(topics=set(self._pubs))
        self._peek = None
        self.frames = 0
        self.messages_published = 0
        self.ack_timeouts = 0
        self.done = False
        self.error = None
        self.started = False
        self._pending = {}  # stamp_ns -> wall time published, of unacknowledged frames, oldest first
        self._last_clock = None
        # Hooks for an in-process owner (ms-replay): see _emit and _publish_frame.
        self.on_published = None  # f(topic, msgtype, timestamp_ns, raw)
        self.on_frame = None  # f(stamp_ns, wall_time) when an image goes out
        self.on_finished = None  # f()
        self._wait_subs = int(gp('wait_for_subscribers').value)
        self._start_deadline = time.monotonic() + float(gp('start_timeout').value)
        self._timer = self.create_timer(0.002 if self.rate > 0 else 0.05, self._on_timer)
        self._autostart = bool(gp('autostart').value)

    @property
    def pending_frames(self):
        """Frames published at rate 0 and not acknowledged yet."""
        return len(self._pending)

    # -- control ----------------------------------------------------------------------------
    def start(self):
        """Begin playing now (ms-replay calls this once the graph is connected)."""
        if self.started:
            return
        self.started = True
        self._wall0 = time.monotonic()
        self._bag0 = None
        if self.rate == 0:
            self._pump()
        else:
            self._play_due()

    def _ready(self):
        if self._wait_subs and any(p.get_subscription_count() < self._wait_subs
                                   for p in self._pubs.values()):
            return False
        return True

    def _on_timer(self):
        if self.done:
            return
        if not self.started:
            if not self._autostart:
                return
            if self._ready() or time.monotonic() > self._start_deadline:
                if not self._ready():
                    self.get_logger().warning('starting before every subscriber matched')
                self.start()
            return
        if self.rate > 0:
            self._play_due()
        elif self._pending:
            stamp, sent = next(iter(self._pending.items()))
            if time.monotonic() - sent > self.ack_timeout:
                self.ack_timeouts += 1
                if self.ack_timeouts == 1:
                    self.get_logger().warning(
                        f'frame {stamp} not acknowledged within {self.ack_timeout} s; '
                        'moving on (logged once)')
                del self._pending[stamp]
                self._pump()

    # -- playing ----------------------------------------------------------------------------
    def _next(self):
        if self._peek is None:
            try:
                self._peek = next(self._messages)
            except StopIteration:
                return None
            except BagError as err:
                # A truncated bag: keep what was played, report the rest once.
                self.error = str(err)
                self.get_logger().error(self.error)
                return None
        return self._peek

    def _finish(self):
        if not self.done:
            self.done = True
            self._timer.cancel()
            if self.on_finished is not None:
                self.on_finished()

    def _emit(self, item):
        topic, msgtype, ts, raw = item
        self._peek = None
        if self._clock_pub is not None and (self._last_clock is None or ts > self._last_clock):
            self._last_clock = ts
            self._clock_pub.publish(Clock(clock=ns_to_stamp(ts)))
        stamp = None
        if topic == self.frame_topic:
            stamp = stamp_to_ns(deserialize_message(raw, self._frame_class).header.stamp)
            if self.on_frame is not None:
                self.on_frame(stamp, time.monotonic())
        self._pubs[topic].publish(raw)
        self.messages_published += 1
        if self.on_published is not None:
            self.on_published(topic, msgtype, ts, raw)
        if stamp is not None:
            self.frames += 1
        return stamp

    def _play_due(self):
        while (item := self._next()) is not None:
            if self._bag0 is None:
                self._bag0 = item[2]
            # The clock read anew per message: publishing a frame takes a millisecond or so.
            wait = (item[2] - self._bag0) * 1e-9 / self.rate - (time.monotonic() - self._wall0)
            if wait > _EARLY_S:
                # Sleep until this message is due: a fast polling timer would cost the
                # pipeline a wait-set rebuild every few milliseconds, for nothing.
                self._sleep_until_due(int(wait * 1e9))
                return
            self._emit(item)
        self._finish()

    def _sleep_until_due(self, wait_ns):
        """Set the timer to fire in wait_ns, unless it already fires then.

        rclpy's EventsExecutor (Jazzy) sometimes runs a timer callback again right after it was
        reset; each reset then queued the next run, and the player spun in that loop for the
        rest of the bag: 2,800-35,000 calls of _play_due for the 90 frames of transparent 46
        (110-170 when it did not happen), the GIL of the whole replay taken from the tracker.
        A spurious call now finds the timer already due for this message and leaves it alone.
        """
        until = self._timer.time_until_next_call()
        if until is not None and abs(until - wait_ns) <= _EARLY_S * 1e9:
            return
        self._timer.timer_period_ns = wait_ns
        self._timer.reset()

    def _pump(self):
        """Rate 0: publish frame by frame while fewer than max_in_flight await acknowledgement."""
        while len(self._pending) < self.max_in_flight:
            item = self._next()
            if item is None:
                self._finish()
                return
            stamp = self._emit(item)
            if stamp is not None and self._acks and not self._acknowledged(stamp):
                self._pending[stamp] = time.monotonic()
        if self._next() is None:
            self._finish()  # everything is out; the owner waits for the last answers itself

    def _acknowledged(self, stamp):
        topics = self._main_acks if self._warm else self._warmup_acks
        return all(self._acks[t] >= stamp for t in topics)

    def _on_ack(self, topic, msg):
        self._settle(topic, stamp_to_ns(msg.header.stamp))

    def acknowledge(self, stamp_ns):
        """The pipeline has finished the frame of stamp_ns (needs direct_ack=True; executor thread)."""
        self._settle(DIRECT_ACK, int(stamp_ns))

    def _settle(self, topic, stamp):
        # Real-time playback waits for nobody: answers are then only latency records.
        if topic not in self._acks:
            return
        # The pipeline is first in, first out: an answer for a stamp settles every older frame.
        self._acks[topic] = max(self._acks[topic], stamp)
        if topic in self._main_acks:
            self._warm = True
        settled = [s for s in self._pending if self._acknowledged(s)]
        for s in settled:
            del self._pending[s]
        if settled:
            self._pump()


def main(args=None):
    def make():
        node = BagPlayer()
        node.on_finished = lambda: node.get_logger().info(
            f'played {node.messages_published} messages, {node.frames} frames')
        return node

    def spin_until_played(node):
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    return run_node('bag_player', make, args, spin=spin_until_played,
                    user_errors=(BagError, ValueError, ParameterException))


if __name__ == '__main__':
    sys.exit(main())
