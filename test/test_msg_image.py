"""Image and CompressedImage conversions: exact round trips, padding, endianness, errors."""
import sys

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from sensor_msgs.msg import CompressedImage, Image

from msg_conversions.errors import ConversionError
from msg_conversions.image import (ENCODINGS, compressed_to_numpy, encoding_info, image_to_numpy,
                                   numpy_to_compressed, numpy_to_image, to_gray8)

CORE = ['mono8', 'mono16', 'rgb8', 'bgr8', 'rgba8', 'bgra8', '16UC1', '32FC1',
        '8UC1', '8UC3', '16SC1', '32SC1', '64FC1', '32FC3']


def _random_image(rng, encoding, h, w):
    dtype, channels = encoding_info(encoding)
    shape = (h, w) if channels == 1 else (h, w, channels)
    if dtype.kind == 'f':
        return rng.standard_normal(shape).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, endpoint=True, dtype=dtype)


def _hand_made(arr, encoding, pad, bigendian):
    """An Image built independently of numpy_to_image: padded rows, chosen byte order."""
    dtype, channels = encoding_info(encoding)
    h, w = arr.shape[:2]
    row = w * channels * dtype.itemsize
    src = arr.astype(dtype.newbyteorder('>' if bigendian else '<'))
    rows = src.reshape(h, row // dtype.itemsize if dtype.itemsize else 0).view(np.uint8) \
        if h * w else np.zeros((h, 0), np.uint8)
    data = np.zeros((h, row + pad), np.uint8)
    data[:, :row] = rows.reshape(h, row)
    data[:, row:] = 0xAB  # garbage in the padding must be ignored
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=bigendian, step=row + pad)
    msg.data = data.tobytes()
    return msg


@settings(max_examples=60, deadline=None)
@given(encoding=st.sampled_from(CORE), h=st.integers(0, 9), w=st.integers(0, 9),
       pad=st.integers(0, 7), bigendian=st.booleans(), seed=st.integers(0, 2**31))
def test_reads_padded_rows_in_either_byte_order(encoding, h, w, pad, bigendian, seed):
    arr = _random_image(np.random.default_rng(seed), encoding, h, w)
    out = image_to_numpy(_hand_made(arr, encoding, pad, bigendian))
    assert out.shape == arr.shape
    assert out.dtype == arr.dtype and out.dtype.isnative
    np.testing.assert_array_equal(out, arr)


@settings(max_examples=40, deadline=None)
@given(encoding=st.sampled_from(sorted(ENCODINGS)), h=st.integers(1, 8), w=st.integers(1, 8),
       seed=st.integers(0, 2**31))
def test_numpy_image_numpy_round_trip_every_encoding(encoding, h, w, seed):
    arr = _random_image(np.random.default_rng(seed), encoding, h, w)
    msg = numpy_to_image(arr, encoding)
    assert msg.encoding == encoding
    assert msg.step == w * arr.itemsize * (arr.shape[2] if arr.ndim == 3 else 1)
    assert len(msg.data) == h * msg.step
    assert bool(msg.is_bigendian) == (sys.byteorder == 'big')
    np.testing.assert_array_equal(image_to_numpy(msg), arr)


def test_data_is_array_of_bytes_and_header_is_kept():
    from std_msgs.msg import Header
    header = Header(frame_id='cam')
    header.stamp.sec = 7
    msg = numpy_to_image(np.zeros((2, 3), np.uint8), 'mono8', header)
    assert msg.data.typecode == 'B'
    assert msg.header.frame_id == 'cam' and msg.header.stamp.sec == 7


def test_unpadded_native_read_is_zero_copy():
    arr = np.arange(12, dtype=np.uint16).reshape(3, 4)
    msg = numpy_to_image(arr, 'mono16')
    out = image_to_numpy(msg)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))


def test_non_native_input_array_is_written_native():
    arr = np.arange(6, dtype='>u2').reshape(2, 3) * 300
    np.testing.assert_array_equal(image_to_numpy(numpy_to_image(arr, 'mono16')), arr)


def test_accepts_list_and_bytes_data():
    msg = Image(height=1, width=3, encoding='mono8', step=3)
    msg.data = [1, 2, 3]
    np.testing.assert_array_equal(image_to_numpy(msg), [[1, 2, 3]])


def test_rosbags_messages_are_read_too():
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    arr = np.arange(24, dtype=np.uint16).reshape(3, 4, 2) * 1000
    msg = store.deserialize_cdr(serialize_message(numpy_to_image(arr, '16UC2')), 'sensor_msgs/msg/Image')
    assert isinstance(msg.data, np.ndarray)
    np.testing.assert_array_equal(image_to_numpy(msg), arr)


@pytest.mark.parametrize('mutate, message', [
    (lambda m: setattr(m, 'encoding', 'yuv422_weird'), "unsupported image encoding 'yuv422_weird'"),
    (lambda m: setattr(m, 'step', 5), 'image step 5 is smaller than width 4 x 3 bytes per pixel'),
    (lambda m: setattr(m, 'data', bytes(35)),
     'image data has 35 bytes, expected height 3 x step 12 = 36'),
    (lambda m: setattr(m, 'height', 4), 'image data has 36 bytes, expected height 4 x step 12 = 48'),
])
def test_malformed_image_messages(mutate, message):
    msg = numpy_to_image(np.zeros((3, 4, 3), np.uint8), 'rgb8')
    mutate(msg)
    with pytest.raises(ConversionError, match='^' + message.replace('(', r'\(')) as info:
        image_to_numpy(msg)
    assert '\n' not in str(info.value)


@pytest.mark.parametrize('arr, encoding, message', [
    (np.zeros((3, 4), np.uint8), 'rgb8', r'array of shape \(3, 4\) does not fit encoding .rgb8.'),
    (np.zeros((3, 4), np.float64), 'mono8', 'array dtype float64 does not match encoding .mono8.'),
    (np.zeros((3, 4), np.uint8), 'nope', "unsupported image encoding 'nope'"),
])
def test_numpy_to_image_rejects_mismatch(arr, encoding, message):
    with pytest.raises(ConversionError, match=message):
        numpy_to_image(arr, encoding)


def test_to_gray8():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (5, 6, 3), dtype=np.uint8)
    expected = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(to_gray8(rgb, 'rgb8'), expected)
    np.testing.assert_array_equal(to_gray8(rgb[:, :, ::-1].copy(), 'bgr8'), expected)
    rgba = np.dstack([rgb, np.full((5, 6), 9, np.uint8)])
    np.testing.assert_array_equal(to_gray8(rgba, 'rgba8'), expected)
    np.testing.assert_array_equal(to_gray8(rgba[:, :, [2, 1, 0, 3]].copy(), 'bgra8'), expected)
    mono16 = np.array([[0, 255, 256, 65535]], np.uint16)
    np.testing.assert_array_equal(to_gray8(mono16, 'mono16'), [[0, 0, 1, 255]])
    np.testing.assert_array_equal(to_gray8(mono16, '16UC1'), [[0, 0, 1, 255]])
    f = np.array([[-1.0, 0.0, 0.5, 1.0, 2.0, np.nan]], np.float32)
    np.testing.assert_array_equal(to_gray8(f, '32FC1'), [[0, 0, 128, 255, 255, 0]])
    assert to_gray8(rgb[:, :, 0], 'mono8').dtype == np.uint8
    bayer = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    np.testing.assert_array_equal(to_gray8(bayer, 'bayer_rggb8'),
                                  cv2.cvtColor(bayer, cv2.COLOR_BayerBG2GRAY))
    with pytest.raises(ConversionError, match='does not fit encoding'):
        to_gray8(rgb, 'mono8')


@pytest.mark.parametrize('encoding', ['mono8', 'mono16', 'bgr8', 'rgb8', 'bgra8', 'rgba8', 'bgr16'])
def test_png_round_trip_is_exact(encoding):
    arr = _random_image(np.random.default_rng(1), encoding, 7, 9)
    msg = numpy_to_compressed(arr, 'png', encoding=encoding)
    assert msg.format == 'png'
    long_form = numpy_to_compressed(arr, 'png', encoding=encoding, format_style='image_transport')
    mono = encoding.startswith('mono')
    suffix = '' if mono else ' ' + encoding.replace('rgb', 'bgr')
    assert long_form.format == f'{encoding}; png compressed{suffix}'
    assert bytes(long_form.data) == bytes(msg.data)
    out, out_encoding = compressed_to_numpy(msg)
    if encoding.startswith('rgb'):
        arr = arr[:, :, [2, 1, 0, 3][:arr.shape[2]]]
    assert out_encoding == encoding.replace('rgb', 'bgr')
    np.testing.assert_array_equal(out, arr)


@pytest.mark.parametrize('encoding, channels', [('bgr8', 3), ('rgb8', 3), ('mono8', 1)])
def test_jpeg_round_trip_is_close(encoding, channels):
    # A smooth image: jpeg's error stays small there.
    yy, xx = np.mgrid[0:48, 0:64]
    base = (2 * xx + yy).astype(np.uint8)
    arr = base if channels == 1 else np.dstack([base, 255 - base, base // 2])
    msg = numpy_to_compressed(arr, 'jpeg', encoding=encoding, quality=95)
    assert msg.format == 'jpeg'
    out, out_encoding = compressed_to_numpy(msg)
    assert out_encoding == ('mono8' if channels == 1 else 'bgr8')
    if encoding == 'rgb8':
        arr = arr[:, :, ::-1]
    assert out.shape == arr.shape
    assert np.abs(out.astype(int) - arr).mean() < 2.0


def test_compressed_errors():
    with pytest.raises(ConversionError, match="^compressed image of format 'jpeg' .* could not be decoded"):
        compressed_to_numpy(CompressedImage(format='jpeg', data=b'not a jpeg at all'))
    with pytest.raises(ConversionError, match='has no data'):
        compressed_to_numpy(CompressedImage(format='png'))
    with pytest.raises(ConversionError, match="unsupported compression format 'bmp'"):
        numpy_to_compressed(np.zeros((2, 2), np.uint8), 'bmp', encoding='mono8')
    with pytest.raises(ConversionError, match='jpeg takes 8-bit'):
        numpy_to_compressed(np.zeros((2, 2), np.uint16), 'jpeg', encoding='mono16')
    with pytest.raises(ConversionError, match='does not fit encoding'):
        numpy_to_compressed(np.zeros((2, 2), np.uint8), 'png', encoding='bgr8')
