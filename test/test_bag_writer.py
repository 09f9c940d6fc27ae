"""BagWriter: rosbag2 mcap directories readable by rosbags and mcap, byte-for-byte deterministic."""
import pytest
import yaml
from geometry_msgs.msg import Pose, PoseArray
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability
from sensor_msgs.msg import Image
from std_msgs.msg import String

from ms_ros.bagio.writer import BagWriter, normalise_msgtype, qos_profiles

T0 = 1_700_000_000 * 10**9


def _image(k):
    msg = Image(height=2, width=3, encoding='mono8', step=3, data=bytes(range(k, k + 6)))
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, k
    return msg


def _write(path, n=5, level=None):
    with BagWriter(path, compression_level=level) as bag:
        bag.set_custom_data('ms_ros.test', 'hello')
        img = bag.add_topic('/camera/image_raw', Image)
        bag.add_topic('/chatter', 'std_msgs/String')
        bag.add_topic('/poses', 'geometry_msgs/msg/PoseArray')
        for k in range(n):
            bag.write(img, T0 + k, serialize_message(_image(k)))
            bag.write('/chatter', T0 + k, serialize_message(String(data=f'hello {k}')))
            poses = PoseArray(poses=[Pose()] * k)
            bag.write('/poses', T0 + k, serialize_message(poses))
    return path


def test_roundtrip_with_rosbags_anyreader(tmp_path):
    bag = _write(tmp_path / 'bag')
    assert sorted(p.name for p in bag.iterdir()) == ['bag.mcap', 'metadata.yaml']
    with AnyReader([bag]) as reader:
        types = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert types == {'/camera/image_raw': ('sensor_msgs/msg/Image', 5),
                         '/chatter': ('std_msgs/msg/String', 5),
                         '/poses': ('geometry_msgs/msg/PoseArray', 5)}
        seen = {}
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            seen.setdefault(conn.topic, []).append((t, msg))
    assert [t for t, _ in seen['/chatter']] == [T0 + k for k in range(5)]
    assert [m.data for _, m in seen['/chatter']] == [f'hello {k}' for k in range(5)]
    assert [bytes(m.data) for _, m in seen['/camera/image_raw']] == \
        [bytes(range(k, k + 6)) for k in range(5)]
    assert [len(m.poses) for _, m in seen['/poses']] == list(range(5))


def test_readable_by_mcap_package(tmp_path):
    bag = _write(tmp_path / 'bag')
    with open(bag / 'bag.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        out = [(ch.topic, msg.log_time, dec) for _, ch, msg, dec in reader.iter_decoded_messages()]
        summary = reader.get_summary()
    assert len(out) == 15
    assert summary.statistics.message_count == 15
    chatter = [d.data for topic, _, d in out if topic == '/chatter']
    assert chatter == [f'hello {k}' for k in range(5)]
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}


def test_qos_sensor_data_for_images_reliable_otherwise(tmp_path):
    bag = _write(tmp_path / 'bag')
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
           for t in meta['topics_with_message_count']}
    assert qos['/camera/image_raw'][0]['reliability'] == 'best_effort'
    assert qos['/camera/image_raw'][0]['depth'] == 5
    assert qos['/chatter'][0]['reliability'] == 'reliable'
    assert qos['/chatter'][0]['durability'] == 'volatile'
    assert qos['/chatter'][0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert meta['custom_data'] == {'ms_ros.test': 'hello'}
    assert meta['storage_identifier'] == 'mcap' and meta['message_count'] == 15
    assert meta['starting_time']['nanoseconds_since_epoch'] == T0
    with AnyReader([bag]) as reader:
        rel = {c.topic: c.ext.offered_qos_profiles[0].reliability for c in reader.connections}
    assert rel['/camera/image_raw'] == QosReliability.BEST_EFFORT
    assert rel['/poses'] == QosReliability.RELIABLE


def test_same_input_same_bytes(tmp_path):
    a = _write(tmp_path / 'a' / 'bag')
    b = _write(tmp_path / 'b' / 'bag')
    for name in ('bag.mcap', 'metadata.yaml'):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    c = _write(tmp_path / 'c' / 'bag', n=4)
    assert (c / 'bag.mcap').read_bytes() != (a / 'bag.mcap').read_bytes()


def test_compression_level_is_honoured_and_deterministic(tmp_path):
    a = _write(tmp_path / 'a' / 'bag', n=50, level=19)
    b = _write(tmp_path / 'b' / 'bag', n=50, level=19)
    c = _write(tmp_path / 'c' / 'bag', n=50, level=1)
    assert (a / 'bag.mcap').read_bytes() == (b / 'bag.mcap').read_bytes()
    assert (a / 'bag.mcap').read_bytes() != (c / 'bag.mcap').read_bytes()
    with AnyReader([a]) as reader:
        assert sum(1 for _ in reader.messages()) == 150


def test_errors(tmp_path):
    with BagWriter(tmp_path / 'bag') as bag:
        bag.add_topic('/x', 'std_msgs/msg/String')
        with pytest.raises(ValueError, match='added twice'):
            bag.add_topic('/x', 'std_msgs/msg/String')
        with pytest.raises(KeyError, match='/y'):
            bag.write('/y', 0, b'')
    with pytest.raises(Exception, match='exists'):
        BagWriter(tmp_path / 'bag')
    with pytest.raises(ValueError, match='storage'):
        BagWriter(tmp_path / 'other', storage='sqlite3')
    with pytest.raises(ValueError, match='QoS profile'):
        qos_profiles('fast', 'std_msgs/msg/String')


def test_failed_write_leaves_no_metadata(tmp_path):
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / 'bag') as bag:
            bag.add_topic('/x', 'std_msgs/msg/String')
            raise RuntimeError('boom')
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()


def test_msgtype_names_and_qos_dicts():
    assert normalise_msgtype('sensor_msgs/Image') == 'sensor_msgs/msg/Image'
    assert normalise_msgtype(Image) == 'sensor_msgs/msg/Image'
    with pytest.raises(ValueError):
        normalise_msgtype('Image')
    (q,) = qos_profiles({'reliability': 'best_effort', 'depth': 7}, 'std_msgs/msg/String')
    assert q.reliability == QosReliability.BEST_EFFORT and q.depth == 7


def test_cdr_padding_is_zero_filled(tmp_path):
    # rclpy leaves the 3 alignment bytes after an empty frame_id uninitialised.
    raw = bytearray(serialize_message(_image(1)))
    assert raw[12:17] == b'\x01\x00\x00\x00\x00'  # frame_id: length 1, '\0'
    dirty, clean = bytes(raw[:17] + b'xyz' + raw[20:]), bytes(raw[:17] + b'\0\0\0' + raw[20:])
    for name, data in (('dirty', dirty), ('clean', clean)):
        with BagWriter(tmp_path / name / 'bag') as bag:
            bag.write(bag.add_topic('/camera/image_raw', Image), T0, data)
    assert (tmp_path / 'dirty' / 'bag' / 'bag.mcap').read_bytes() == \
        (tmp_path / 'clean' / 'bag' / 'bag.mcap').read_bytes()
    with AnyReader([tmp_path / 'dirty' / 'bag']) as reader:
        (conn, _, data), = reader.messages()
        assert data == clean and bytes(reader.deserialize(data, conn.msgtype).data) == bytes(
            range(1, 7))
