"""bag reader, bag_player and bag_recorder: byte-exact round trips over real DDS."""
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, PointCloud2

from msg_conversions.camera_info import Intrinsics, intrinsics_to_camera_info
from msg_conversions.clouds import features_to_cloud, make_features
from msg_conversions.image import numpy_to_image
from msg_conversions.stamps import make_header, stamp_to_ns
from ros_helpers import spin_until as _spin_until
from ms_ros.bagio.reader import BagError, open_bag
from ms_ros.bagio.writer import BagWriter
from ms_ros.nodes.bag_player import BagPlayer
from ms_ros.nodes.bag_recorder import BagRecorder

T0 = 1_000_000_000_000
N_FRAMES = 12


def _write_bag(path):
    rng = np.random.default_rng(0)
    info = intrinsics_to_camera_info(Intrinsics(np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]]),
                                                np.zeros(5), 64, 48, 'plumb_bob'))
    with BagWriter(path) as w:
        img = w.add_topic('/camera/image_raw', 'sensor_msgs/msg/Image')
        cam = w.add_topic('/camera/camera_info', 'sensor_msgs/msg/CameraInfo')
        feat = w.add_topic('/ground_truth/labels', 'sensor_msgs/msg/PointCloud2')
        for k in range(N_FRAMES):
            ts = T0 + k * 50_000_000
            header = make_header(ts, 'cam')
            info.header = header
            w.write(cam, ts, serialize_message(info))
            w.write(img, ts, serialize_message(numpy_to_image(
                rng.integers(0, 255, (48, 64), dtype=np.uint8), 'mono8', header)))
            w.write(feat, ts + 1, serialize_message(features_to_cloud(
                make_features(np.arange(5), rng.random((5, 2)) * 40), header)))


def _all(path):
    with open_bag(path) as r:
        return list(r.messages())




def test_reader_formats_and_errors(tmp_path):
    bag = tmp_path / 'a'
    _write_bag(bag)
    msgs = _all(bag)
    assert len(msgs) == 3 * N_FRAMES
    assert [m[2] for m in msgs] == sorted(m[2] for m in msgs)
    mcap = next(bag.glob('*.mcap'))
    assert _all(mcap) == msgs  # a bare .mcap reads the same
    with open_bag(bag) as r:
        assert r.image_topic() == ('/camera/image_raw', 'sensor_msgs/msg/Image')
        assert r.topics['/camera/camera_info'].count == N_FRAMES
        with pytest.raises(BagError, match='not an image'):
            r.image_topic('/camera/camera_info')
    with pytest.raises(BagError, match='no such file'):
        open_bag(tmp_path / 'missing')
    # The same messages from a sqlite3 rosbag2.
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(tmp_path / 'sq', version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {}
        for topic, msgtype, t, raw in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], t, raw)
    assert _all(tmp_path / 'sq') == msgs
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    with pytest.raises(BagError, match='cut.mcap: cannot read bag: truncated') as err:
        with open_bag(cut) as r:
            list(r.messages())
    assert '\n' not in str(err.value)


def test_reader_converts_ros1_to_cdr(tmp_path):
    from rclpy.serialization import deserialize_message
    ts = get_typestore(Stores.ROS1_NOETIC)
    Img, Hdr, Time = (ts.types[t] for t in ('sensor_msgs/msg/Image', 'std_msgs/msg/Header',
                                            'builtin_interfaces/msg/Time'))
    with Writer1(tmp_path / 'r1.bag') as w:
        conn = w.add_connection('/cam/image', 'sensor_msgs/msg/Image', typestore=ts)
        for k in range(3):
            m = Img(header=Hdr(seq=k, stamp=Time(sec=k, nanosec=7), frame_id='cam'), height=2,
                    width=3, encoding='mono8', is_bigendian=0, step=3,
                    data=np.arange(6, dtype=np.uint8) + k)
            w.write(conn, k * 10**9 + 1, ts.serialize_ros1(m, 'sensor_msgs/msg/Image'))
    with open_bag(tmp_path / 'r1.bag') as r:
        assert r.image_topic() == ('/cam/image', 'sensor_msgs/msg/Image')
        out = list(r.messages())
    assert len(out) == 3
    for k, (topic, msgtype, t, raw) in enumerate(out):
        msg = deserialize_message(raw, Image)
        assert (t, msg.header.stamp.sec, msg.header.stamp.nanosec) == (k * 10**9 + 1, k, 7)
        assert msg.header.frame_id == 'cam' and list(msg.data) == list(range(k, k + 6))


def test_player_recorder_round_trip_is_byte_identical(ctx, tmp_path):
    src, dst = tmp_path / 'src', tmp_path / 'dst'
    _write_bag(src)
    topics = ['/camera/image_raw', '/camera/camera_info', '/ground_truth/labels']
    player = BagPlayer(context=ctx, parameter_overrides=[
        Parameter('bag', value=str(src)), Parameter('rate', value=0.0),
        Parameter('wait_for_subscribers', value=1)])
    recorder = BagRecorder(context=ctx, parameter_overrides=[
        Parameter('output', value=str(dst)), Parameter('topics', value=topics)])
    clocks = []
    clock_node = rclpy.create_node('clock_listener', context=ctx)
    clock_node.create_subscription(Clock, '/clock', lambda m: clocks.append(stamp_to_ns(m.clock)), 100)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (player, recorder, clock_node):
        ex.add_node(n)
    assert _spin_until(ex, lambda: player.done and sum(recorder.counts.values()) == 3 * N_FRAMES)
    _spin_until(ex, lambda: len(clocks) >= N_FRAMES * 2, timeout=2.0)
    recorder.close()
    assert player.frames == N_FRAMES and player.ack_timeouts == 0
    original, recorded = _all(src), _all(dst)
    for topic in topics:
        a = [(ty, raw) for t, ty, _, raw in original if t == topic]
        b = [(ty, raw) for t, ty, _, raw in recorded if t == topic]
        assert a == b, topic
    with open_bag(dst) as r:
        assert r.topics['/camera/image_raw'].msgtype == 'sensor_msgs/msg/Image'
        assert r.topics['/camera/image_raw'].qos[0].reliability.name == 'RELIABLE'
    # /clock follows bag time, monotonically, covering every distinct receive time.
    assert clocks == sorted(clocks) and set(clocks) == {m[2] for m in original}
    for n in (player, recorder, clock_node):
        n.destroy_node()


def test_rate_zero_waits_for_the_acknowledgement_of_each_frame(ctx, tmp_path):
    src = tmp_path / 'src'
    _write_bag(src)
    player = BagPlayer(context=ctx, parameter_overrides=[
        Parameter('bag', value=str(src)), Parameter('rate', value=0.0),
        Parameter('wait_for_subscribers', value=1), Parameter('topics', value=['/camera/image_raw']),
        Parameter('ack_topics', value=['/features']), Parameter('ack_timeout', value=5.0)])
    echo = rclpy.create_node('echo', context=ctx)
    pub = echo.create_publisher(PointCloud2, '/features', 10)
    in_flight = []
    max_in_flight = [0]

    def on_image(msg):
        in_flight.append(msg.header)
        max_in_flight[0] = max(max_in_flight[0], len(in_flight))

    echo.create_subscription(Image, '/camera/image_raw', on_image,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    # Answer slowly (a busy pipeline): the player must not run ahead.
    echo.create_timer(0.01, lambda: in_flight and pub.publish(
        features_to_cloud(make_features([1], [[1.0, 2.0]]), in_flight.pop(0))))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(player)
    ex.add_node(echo)
    assert _spin_until(ex, lambda: player.done)
    assert player.frames == N_FRAMES and player.ack_timeouts == 0
    assert max_in_flight[0] == 1
    player.destroy_node()
    echo.destroy_node()


def _real_time_player(ctx, tmp_path, rate=1.0):
    """(player at `rate` without /clock on a fresh test bag, an executor spinning it)."""
    src = tmp_path / 'src'
    _write_bag(src)
    player = BagPlayer(context=ctx, parameter_overrides=[
        Parameter('bag', value=str(src)), Parameter('rate', value=float(rate)),
        Parameter('publish_clock', value=False)])
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(player)
    return player, ex


def test_rate_one_plays_in_real_time(ctx, tmp_path):
    player, ex = _real_time_player(ctx, tmp_path)
    t0 = time.monotonic()
    player.start()
    assert _spin_until(ex, lambda: player.done)
    elapsed = time.monotonic() - t0
    span = (N_FRAMES - 1) * 0.05
    assert span - 0.02 < elapsed < span + 0.5
    player.destroy_node()


def test_real_time_player_sleeps_until_each_message_is_due(ctx, tmp_path):
    """At rate > 0 the timer wakes about once per bag timestamp, never ahead of a message."""
    player, ex = _real_time_player(ctx, tmp_path)
    sent = []
    player.on_frame = lambda stamp, wall: sent.append((stamp, wall))
    wakes = 0
    t0 = time.monotonic()
    player.start()
    while not player.done and time.monotonic() - t0 < 5.0:
        ex.spin_once(timeout_sec=0.2)
        wakes += 1
    assert player.done and [s for s, _ in sent] == [T0 + k * 50_000_000 for k in range(N_FRAMES)]
    early = [(w - t0) - (s - T0) * 1e-9 for s, w in sent]
    assert min(early) > -0.001            # nothing goes out before it is due
    assert np.median(early) < 0.02        # nor much after, on a busy machine
    # Twelve timestamps (images one ns before their labels): a 2 ms polling timer woke ~280 times.
    assert wakes < 4 * 2 * N_FRAMES
    player.destroy_node()


def test_a_spurious_timer_call_leaves_the_wait_alone(ctx, tmp_path):
    """A second timer callback before the next message is due (rclpy's EventsExecutor makes them)
    neither publishes nor resets the timer: each reset fed another spurious call, and the player
    spun in that loop for the rest of the bag. At rate 0.25 (200 ms between frames): a start
    that took over 50 ms on a busy machine had made the second frame due at once."""
    player, ex = _real_time_player(ctx, tmp_path, rate=0.25)

    class CountingTimer:
        def __init__(self, timer):
            self.timer, self.resets = timer, 0

        def reset(self):
            self.resets += 1
            self.timer.reset()

        def __getattr__(self, name):
            return getattr(self.timer, name)

        def __setattr__(self, name, value):
            if name in ('timer', 'resets'):
                object.__setattr__(self, name, value)
            else:
                setattr(self.timer, name, value)

    timer = player._timer = CountingTimer(player._timer)
    player.start()                        # the first frame goes out; the timer waits for the next
    assert timer.resets == 1 and player.frames == 1
    published = player.messages_published
    for _ in range(5):
        player._on_timer()                # spurious: nothing is due yet
    assert player.messages_published == published and timer.resets == 1
    assert 0.0 < timer.time_until_next_call() * 1e-9 <= 0.2
    assert _spin_until(ex, lambda: player.done)
    assert player.frames == N_FRAMES
    player.destroy_node()


def test_in_flight_window_and_timeout(ctx, tmp_path):
    """max_in_flight frames go out ahead; an unanswered frame is given up after ack_timeout."""
    src = tmp_path / 'src'
    _write_bag(src)
    player = BagPlayer(context=ctx, parameter_overrides=[
        Parameter('bag', value=str(src)), Parameter('rate', value=0.0),
        Parameter('wait_for_subscribers', value=1), Parameter('topics', value=['/camera/image_raw']),
        Parameter('ack_topics', value=['/features']), Parameter('max_in_flight', value=3),
        Parameter('ack_timeout', value=0.2)])
    echo = rclpy.create_node('echo', context=ctx)
    pub = echo.create_publisher(PointCloud2, '/features', 10)
    received, arrival, in_flight, answered = [], [], [0], [0]

    def on_image(msg):
        received.append(msg.header)
        arrival.append(time.monotonic())
        if answered[0] < 4:  # before the silence: the window alone limits the player
            in_flight[0] = max(in_flight[0], len(received) - answered[0])

    def answer():
        # The pipeline answers the first four frames, then goes silent.
        while answered[0] < min(len(received), 4):
            pub.publish(features_to_cloud(make_features([1], [[1.0, 2.0]]), received[answered[0]]))
            answered[0] += 1
    echo.create_subscription(Image, '/camera/image_raw', on_image,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    echo.create_timer(0.01, answer)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(player)
    ex.add_node(echo)
    assert _spin_until(ex, lambda: player.done and len(received) == N_FRAMES)
    assert player.frames == N_FRAMES
    # Frames 5..9 time out one by one, each freeing a slot; 10..12 are out when the bag ends.
    assert in_flight[0] == 3 and player.ack_timeouts == N_FRAMES - 4 - 3
    player.destroy_node()
    echo.destroy_node()
