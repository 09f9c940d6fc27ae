"""Across hosts: tracker and segmenter in two network namespaces joined by a veth pair, real UDP.

Namespace A runs tracker_node and a probe that plays the bundled two_bodies images and listens
for labels; namespace B runs segmentation_node. Features cross A -> B and labels B -> A over the
veth link with Fast DDS on UDPv4 only (no shared memory, which would bypass the network). Needs
root and iproute2; skips with the reason otherwise. Prints the image -> labels latency.
"""
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
N_FRAMES = 60

PROBE = textwrap.dedent('''
    import json, sys, time
    import numpy as np, rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image, PointCloud2
    from msg_conversions.stamps import stamp_to_ns
    from ms_ros.bagio.reader import open_bag
    bag, n_frames, budget = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    with open_bag(bag) as r:
        images = [deserialize_message(raw, Image) for _, _, _, raw in r.messages(topics={'/camera/image_raw'})]
    ctx = rclpy.Context(); rclpy.init(context=ctx)
    node = rclpy.create_node('netns_probe', context=ctx)
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Image, '/camera/image_raw', qos)
    sent, lat, sizes, frames = {}, [], [], []
    def on_labels(msg):
        stamp = stamp_to_ns(msg.header.stamp)
        t = sent.get(stamp)
        if t is not None:
            lat.append((time.monotonic() - t) * 1e3); sizes.append(msg.width)
            frames.append(stamp)
    node.create_subscription(PointCloud2, '/segmentation/labels', on_labels, qos)
    t_end = time.monotonic() + budget
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ctx); ex.add_node(node)
    t0 = time.monotonic()
    while time.monotonic() < t_end and not (pub.get_subscription_count() > 0
                                            and node.count_subscribers('/features') > 0
                                            and node.count_publishers('/segmentation/labels') > 0):
        ex.spin_once(timeout_sec=0.05)
    discovery = time.monotonic() - t0
    # Seen in the graph is not yet matched: play the bag (stamps running on) until labels come,
    # then measure over n_frames more.
    # Forward then backward (the scene stays continuous: a jump back to the first frame is a
    # tracker restart to the segmenter), stamps running on at 30 Hz.
    t_first = stamp_to_ns(images[0].header.stamp)
    def play(k):
        i = k % (2 * len(images) - 2)
        img = images[i if i < len(images) else 2 * len(images) - 2 - i]
        stamp = t_first + k * 33_333_333
        img.header.stamp.sec, img.header.stamp.nanosec = divmod(stamp, 10**9)
        sent[stamp] = time.monotonic()
        pub.publish(img)
        t_next = time.monotonic() + 1 / 30
        while time.monotonic() < t_next:
            ex.spin_once(timeout_sec=0.005)
    k = 0
    while not lat and time.monotonic() < t_end:
        play(k)
        k += 1
    warmup = k
    lat.clear(); sizes.clear(); frames.clear()
    for k in range(warmup, warmup + n_frames):
        play(k)
    t_drain = min(t_end, time.monotonic() + 5.0)
    while time.monotonic() < t_drain and len(lat) < n_frames:
        ex.spin_once(timeout_sec=0.02)
    print(json.dumps({'discovery_s': discovery, 'warmup_frames': warmup, 'latency_ms': lat,
                      'points': sizes, 'frames': len(set(frames))}),
          flush=True)
    node.destroy_node(); ctx.try_shutdown()
''')


def _ip(*args, ns=None, check=True):
    cmd = (['ip', 'netns', 'exec', ns] if ns else []) + ['ip', *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=10)


@pytest.fixture
def namespaces():
    """Two namespaces A (10.231.7.1) and B (10.231.7.2) on a veth pair; removed afterwards."""
    if shutil.which('ip') is None:
        pytest.skip('iproute2 (`ip`) not installed: apt-get install iproute2')
    if os.geteuid() != 0:
        pytest.skip('network namespaces need root (CAP_SYS_ADMIN / CAP_NET_ADMIN)')
    tag = f'{os.getpid() % 100000}'
    a, b = f'msr_a{tag}', f'msr_b{tag}'
    va, vb = f'msrva{tag}', f'msrvb{tag}'
    made = []
    try:
        for ns in (a, b):
            res = _ip('netns', 'add', ns, check=False)
            if res.returncode:
                pytest.skip(f'cannot create network namespaces: {res.stderr.strip()}')
            made.append(ns)
        _ip('link', 'add', va, 'type', 'veth', 'peer', 'name', vb)
        for dev, ns, addr in ((va, a, '10.231.7.1/24'), (vb, b, '10.231.7.2/24')):
            _ip('link', 'set', dev, 'netns', ns)
            _ip('addr', 'add', addr, 'dev', dev, ns=ns)
            _ip('link', 'set', dev, 'up', 'multicast', 'on', ns=ns)
            _ip('link', 'set', 'lo', 'up', ns=ns)
            # DDS discovery multicast (239.255.0.1) goes out on the veth, as on a LAN.
            _ip('route', 'add', '224.0.0.0/4', 'dev', dev, ns=ns)
        yield {'a': a, 'b': b, 'va': va, 'vb': vb, 'addr_a': '10.231.7.1', 'addr_b': '10.231.7.2'}
    finally:
        for ns in made:
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True, timeout=10)


def _rx_bytes(ns, dev):
    out = _ip('-j', '-s', 'link', 'show', dev, ns=ns).stdout
    return json.loads(out)[0]['stats64']['rx']['bytes']


def test_tracker_and_segmenter_on_two_hosts(namespaces, tmp_path):
    n = namespaces
    domain = str(200 + os.getpid() % 30)

    def env(peer):
        return dict(os.environ, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                    ROS_STATIC_PEERS=peer, FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
                    RMW_IMPLEMENTATION='rmw_fastrtps_cpp', PYTHONUNBUFFERED='1')
    probe = tmp_path / 'probe.py'
    probe.write_text(PROBE)
    procs = []

    def start(ns, peer, *cmd):
        log = open(tmp_path / f'{len(procs)}.log', 'w')
        procs.append((subprocess.Popen(['ip', 'netns', 'exec', ns, *cmd], env=env(peer), cwd=REPO,
                                       stdout=subprocess.PIPE if cmd[0] == sys.executable else log,
                                       stderr=log, text=True), log))
        return procs[-1][0]
    rx_before = _rx_bytes(n['b'], n['vb'])
    try:
        start(n['b'], n['addr_a'], os.path.join(BIN, 'segmentation_node'), '--ros-args',
              '-p', "background_fit:='off'", '-p', 'run_every:=10', '-p', 'window_frames:=15',
              '-p', 'min_frames:=6', '-p', 'min_track_frames:=6')
        start(n['a'], n['addr_b'], os.path.join(BIN, 'tracker_node'), '--ros-args',
              '-p', 'image_qos:=reliable', '-p', 'image_queue_depth:=50')
        probe_proc = start(n['a'], n['addr_b'], sys.executable, str(probe),
                           os.path.join(REPO, 'bags', 'two_bodies'), str(N_FRAMES), '30')
        out, _ = probe_proc.communicate(timeout=40)
    finally:
        for proc, log in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc, log in procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()
    logs = '\n'.join((tmp_path / f'{i}.log').read_text()[-2000:] for i in range(len(procs)))
    assert probe_proc.returncode == 0, logs
    res = json.loads(out.strip().splitlines()[-1])
    lat = res['latency_ms']
    # Labels for every measured frame (the window is full by then): they crossed B -> A.
    assert res['frames'] >= N_FRAMES - 2, (res, logs)
    assert min(res['points']) > 50
    # Over the wire: the features reached B through its veth, not through shared memory.
    assert _rx_bytes(n['b'], n['vb']) - rx_before > len(lat) * 50 * 16
    p50, p99 = sorted(lat)[len(lat) // 2], sorted(lat)[int(0.99 * (len(lat) - 1))]
    print(f'netns: {len(lat)} labels, discovery {res["discovery_s"]:.2f} s, {res["warmup_frames"]} '
          f'warm-up frames, image -> labels latency '
          f'p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {max(lat):.1f} ms')
