"""PointCloud2 conversions of the feature and label clouds: any layout read, bad layouts rejected."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from sensor_msgs.msg import PointCloud2, PointField

from msg_conversions.clouds import (FEATURE_DTYPE, LABEL_DTYPE, cloud_to_features, cloud_to_labels,
                                    cloud_to_structured, features_to_cloud, labels_to_cloud,
                                    make_features, make_labels, structured_to_cloud)
from msg_conversions.errors import ConversionError

_PF = {'u4': PointField.UINT32, 'f4': PointField.FLOAT32, 'i4': PointField.INT32}


def _random_features(rng, n):
    return make_features(rng.integers(0, 2**32, n, dtype=np.uint32),
                         rng.uniform(-10, 700, (n, 2)), rng.uniform(0, 3, n))


def _random_labels(rng, n):
    return make_labels(rng.integers(0, 2**32, n, dtype=np.uint32),
                       rng.uniform(-10, 700, (n, 2)), rng.integers(-1, 6, n))


def _hand_made_cloud(arr, order, gaps, tail, row_pad, bigendian, height=1):
    """A PointCloud2 built byte by byte: chosen field order, gaps between fields, padded points/rows."""
    endian = '>' if bigendian else '<'
    offsets, off = {}, 0
    for name, gap in zip(order, gaps):
        off += gap
        offsets[name] = off
        off += 4
    point_step = off + tail
    n = arr.size
    width = n // height
    row_step = point_step * width + row_pad
    data = np.full((height, row_step), 0xCD, np.uint8)
    for name in order:
        col = arr[name].astype(arr.dtype.fields[name][0].newbyteorder(endian)).reshape(height, width)
        col_bytes = col.view(np.uint8).reshape(height, width, 4)
        for b in range(4):
            data[:, offsets[name] + b:point_step * width:point_step] = col_bytes[:, :, b]
    msg = PointCloud2(height=height, width=width, is_bigendian=bigendian, point_step=point_step,
                      row_step=row_step, is_dense=True)
    msg.fields = [PointField(name=name, offset=offsets[name],
                             datatype=_PF[arr.dtype.fields[name][0].str[1:]], count=1)
                  for name in order]
    msg.data = data.tobytes()
    return msg


def _assert_same(a, b):
    assert a.dtype == b.dtype and a.shape == b.shape
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name])


@settings(max_examples=50, deadline=None)
@given(kind=st.sampled_from(['features', 'labels']), n=st.integers(0, 20), height=st.sampled_from([1, 3]),
       order=st.permutations(range(4)), gaps=st.lists(st.integers(0, 4), min_size=4, max_size=4),
       tail=st.integers(0, 9), row_pad=st.integers(0, 9), bigendian=st.booleans(),
       seed=st.integers(0, 2**31))
def test_reads_any_field_order_offsets_padding_and_endianness(kind, n, height, order, gaps, tail,
                                                              row_pad, bigendian, seed):
    rng = np.random.default_rng(seed)
    n *= height
    arr = _random_features(rng, n) if kind == 'features' else _random_labels(rng, n)
    names = [arr.dtype.names[i] for i in order]
    msg = _hand_made_cloud(arr, names, gaps, tail, row_pad, bigendian, height)
    out = cloud_to_features(msg) if kind == 'features' else cloud_to_labels(msg)
    _assert_same(out, arr)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 50), seed=st.integers(0, 2**31))
def test_numpy_cloud_numpy_round_trip(n, seed):
    rng = np.random.default_rng(seed)
    feats, labels = _random_features(rng, n), _random_labels(rng, n)
    msg = features_to_cloud(feats)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, n, 16, 16 * n)
    assert msg.is_dense and not msg.is_bigendian
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ('id', 0, PointField.UINT32, 1), ('u', 4, PointField.FLOAT32, 1),
        ('v', 8, PointField.FLOAT32, 1), ('sigma', 12, PointField.FLOAT32, 1)]
    _assert_same(cloud_to_features(msg), feats)
    msg = labels_to_cloud(labels)
    assert msg.fields[3].name == 'label' and msg.fields[3].datatype == PointField.INT32
    assert cloud_to_labels(msg).dtype == LABEL_DTYPE
    _assert_same(cloud_to_labels(msg), labels)


def test_input_in_other_order_and_byte_order_is_canonicalised():
    rng = np.random.default_rng(3)
    feats = _random_features(rng, 10)
    other = np.empty(10, [('sigma', '>f4'), ('extra', 'f8'), ('v', '>f4'), ('u', 'f8'), ('id', '>u4')])
    for name in FEATURE_DTYPE.names:
        other[name] = feats[name]
    other['extra'] = 1.0
    msg = features_to_cloud(other)
    assert [f.name for f in msg.fields] == ['id', 'u', 'v', 'sigma']
    _assert_same(cloud_to_features(msg), feats)


def test_organised_cloud_and_generic_structured_round_trip():
    dtype = np.dtype([('x', '<f8'), ('rgb', 'u1', (3,)), ('n', '>i2')])
    arr = np.zeros((3, 4), dtype)
    arr['x'] = np.arange(12).reshape(3, 4) * 0.5
    arr['rgb'] = np.arange(36).reshape(3, 4, 3)
    arr['n'] = -np.arange(12).reshape(3, 4)
    msg = structured_to_cloud(arr)
    assert (msg.height, msg.width) == (3, 4)
    assert msg.fields[1].count == 3 and msg.fields[2].datatype == PointField.INT16
    out = cloud_to_structured(msg, dtype.newbyteorder('='))
    assert out.shape == (3, 4)
    for name in dtype.names:
        np.testing.assert_array_equal(out[name], arr[name])
    # a subset of the fields is fine
    np.testing.assert_array_equal(cloud_to_structured(msg, [('n', 'i2')])['n'], arr['n'])


def test_rosbags_messages_are_read_too():
    """bagio hands over rosbags' deserialised messages (numpy data, plain ints)."""
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    labels = _random_labels(np.random.default_rng(5), 7)
    raw = serialize_message(labels_to_cloud(labels))
    msg = store.deserialize_cdr(raw, 'sensor_msgs/msg/PointCloud2')
    assert isinstance(msg.data, np.ndarray)
    _assert_same(cloud_to_labels(msg), labels)


def test_label_cloud_data_is_array_of_bytes():
    msg = labels_to_cloud(_random_labels(np.random.default_rng(0), 5))
    assert msg.data.typecode == 'B' and len(msg.data) == 80


def _good():
    return labels_to_cloud(_random_labels(np.random.default_rng(1), 4))


def _set_field(index, **kw):
    def mutate(msg):
        fields = list(msg.fields)
        f = fields[index]
        fields[index] = PointField(name=kw.get('name', f.name), offset=kw.get('offset', f.offset),
                                   datatype=kw.get('datatype', f.datatype), count=kw.get('count', f.count))
        msg.fields = fields
    return mutate


@pytest.mark.parametrize('mutate, message', [
    (_set_field(3, name='class'), "PointCloud2 has no field 'label' (fields: id, u, v, class)"),
    (_set_field(3, datatype=PointField.FLOAT32),
     "PointCloud2 field 'label' has datatype FLOAT32, expected INT32"),
    (_set_field(0, datatype=PointField.INT32), "PointCloud2 field 'id' has datatype INT32, expected UINT32"),
    (_set_field(1, count=2), "PointCloud2 field 'u' has count 2, expected 1"),
    (_set_field(3, offset=14), "PointCloud2 field 'label' at offset 14 overruns point_step 16"),
    (_set_field(2, name='u'), "PointCloud2 has field 'u' twice"),
    (lambda m: setattr(m, 'data', bytes(63)),
     'PointCloud2 data has 63 bytes, expected row_step 64 x height 1 = 64'),
    (lambda m: setattr(m, 'row_step', 60), 'PointCloud2 row_step 60 is smaller than width 4 x point_step 16'),
    (lambda m: setattr(m, 'height', 2),
     'PointCloud2 data has 64 bytes, expected row_step 64 x height 2 = 128'),
])
def test_malformed_clouds(mutate, message):
    msg = _good()
    mutate(msg)
    with pytest.raises(ConversionError) as info:
        cloud_to_labels(msg)
    assert str(info.value) == message


def test_features_cloud_is_not_a_label_cloud():
    msg = features_to_cloud(_random_features(np.random.default_rng(0), 3))
    with pytest.raises(ConversionError, match="no field 'label'"):
        cloud_to_labels(msg)


def test_bad_numpy_input():
    with pytest.raises(ConversionError, match='lacks field'):
        labels_to_cloud(np.zeros(3, [('id', 'u4'), ('u', 'f4'), ('v', 'f4')]))
    with pytest.raises(ConversionError, match='structured array'):
        features_to_cloud(np.zeros((3, 4), np.float32))
    with pytest.raises(ConversionError, match="point field 'label'"):
        labels_to_cloud(np.zeros(3, [('id', 'u4'), ('u', 'f4'), ('v', 'f4'), ('label', 'f8')]))
