"""sensor_msgs/Image and CompressedImage <-> numpy (the subset of cv_bridge this project needs)."""
import sys

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

from msg_conversions._buffer import as_uint8, to_byte_array
from msg_conversions.errors import ConversionError

# encoding -> (numpy base type, channels); names as in sensor_msgs/image_encodings.hpp.
ENCODINGS = {
    'mono8': ('u1', 1), 'mono16': ('u2', 1),
    'rgb8': ('u1', 3), 'bgr8': ('u1', 3), 'rgba8': ('u1', 4), 'bgra8': ('u1', 4),
    'rgb16': ('u2', 3), 'bgr16': ('u2', 3), 'rgba16': ('u2', 4), 'bgra16': ('u2', 4),
    'bayer_rggb8': ('u1', 1), 'bayer_bggr8': ('u1', 1),
    'bayer_gbrg8': ('u1', 1), 'bayer_grbg8': ('u1', 1),
    'bayer_rggb16': ('u2', 1), 'bayer_bggr16': ('u2', 1),
    'bayer_gbrg16': ('u2', 1), 'bayer_grbg16': ('u2', 1),
}
for _bits, _kind in ((8, 'U'), (8, 'S'), (16, 'U'), (16, 'S'), (32, 'S'), (32, 'F'), (64, 'F')):
    _base = {'U': 'u', 'S': 'i', 'F': 'f'}[_kind] + str(_bits // 8)
    for _c in range(1, 5):
        ENCODINGS[f'{_bits}{_kind}C{_c}'] = (_base, _c)

_NATIVE_BIG = sys.byteorder == 'big'

# ROS names the Bayer pattern from the first row, OpenCV from the second (as cv_bridge maps them).
_BAYER_TO_GRAY = {
    'rggb': cv2.COLOR_BayerBG2GRAY, 'bggr': cv2.COLOR_BayerRG2GRAY,
    'gbrg': cv2.COLOR_BayerGR2GRAY, 'grbg': cv2.COLOR_BayerGB2GRAY,
}
_COLOUR_TO_GRAY = {
    'rgb': cv2.COLOR_RGB2GRAY, 'bgr': cv2.COLOR_BGR2GRAY,
    'rgba': cv2.COLOR_RGBA2GRAY, 'bgra': cv2.COLOR_BGRA2GRAY,
}


def encoding_info(encoding):
    """(np.dtype native, channels) of an image encoding; ConversionError if unsupported."""
    try:
        base, channels = ENCODINGS[encoding]
    except (KeyError, TypeError):
        raise ConversionError(
            f'unsupported image encoding {encoding!r} (supported: {", ".join(sorted(ENCODINGS))})'
        ) from None
    return np.dtype(base), channels


def image_to_numpy(msg):
    """sensor_msgs/Image -> native-endian (H,W) or (H,W,C) array, honouring step padding and is_bigendian.

    The result shares memory with msg.data when no copy is needed (unpadded rows, native byte
    order), and is read-only when msg.data is bytes: copy it before writing into it in place.
    """
    dtype, channels = encoding_info(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    pixel_bytes = dtype.itemsize * channels
    if step < width * pixel_bytes:
        raise ConversionError(
            f'image step {step} is smaller than width {width} x {pixel_bytes} bytes per pixel '
            f'of {msg.encoding}')
    buf = as_uint8(msg.data)
    if buf.size != height * step:
        raise ConversionError(
            f'image data has {buf.size} bytes, expected height {height} x step {step} = {height * step}')
    if msg.is_bigendian != _NATIVE_BIG and dtype.itemsize > 1:
        src_dtype = dtype.newbyteorder()
    else:
        src_dtype = dtype
    shape = (height, width, channels)
    if height * width == 0:
        arr = np.zeros(shape, dtype)
    elif step == width * pixel_bytes:
        arr = np.frombuffer(buf, src_dtype).reshape(shape)
    else:
        # Padded rows (and possibly misaligned ones): a strided view, then one packed copy.
        arr = np.ndarray(shape, src_dtype, buffer=buf, strides=(step, pixel_bytes, dtype.itemsize))
        arr = np.ascontiguousarray(arr)
    if src_dtype != dtype:
        arr = arr.astype(dtype)
    return arr[:, :, 0] if channels == 1 else arr


def numpy_to_image(arr, encoding, header=None):
    """(H,W) or (H,W,C) array -> sensor_msgs/Image in native byte order with unpadded rows."""
    dtype, channels = encoding_info(encoding)
    arr = np.asarray(arr)
    if arr.ndim == 2 and channels == 1:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != channels:
        raise ConversionError(
            f'array of shape {arr.shape} does not fit encoding {encoding!r} '
            f'({"(H, W)" if channels == 1 else f"(H, W, {channels})"} expected)')
    if arr.dtype.kind != dtype.kind or arr.dtype.itemsize != dtype.itemsize:
        raise ConversionError(
            f'array dtype {arr.dtype} does not match encoding {encoding!r} ({dtype} expected)')
    arr = np.ascontiguousarray(arr, dtype=dtype)
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = _NATIVE_BIG
    msg.step = msg.width * channels * dtype.itemsize
    msg.data = to_byte_array(arr)
    return msg


def to_gray8(arr, encoding):
    """Image array of any supported encoding -> np.uint8 (H,W) grey for the tracker.

    16-bit input keeps its top 8 bits and float input maps [0, 1] to [0, 255]: fixed scales, not
    per-frame normalisation, so that brightness stays constant from frame to frame (KLT needs it).
    """
    dtype, channels = encoding_info(encoding)
    arr = np.asarray(arr)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    expected_ndim = 2 if channels == 1 else 3
    if arr.ndim != expected_ndim or (channels > 1 and arr.shape[2] != channels):
        raise ConversionError(f'array of shape {arr.shape} does not fit encoding {encoding!r}')
    if arr.dtype == np.uint8:
        grey8 = arr
    elif arr.dtype == np.uint16:
        grey8 = (arr >> 8).astype(np.uint8)
    elif arr.dtype.kind == 'f':
        grey8 = np.clip(np.nan_to_num(arr, nan=0.0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    else:
        grey8 = np.clip(arr, 0, 255).astype(np.uint8)
    if channels == 1:
        if encoding.startswith('bayer_'):
            return cv2.cvtColor(np.ascontiguousarray(grey8), _BAYER_TO_GRAY[encoding[6:10]])
        return grey8
    if channels == 2:
        return np.ascontiguousarray(grey8[:, :, 0])
    # nUCn colour images follow the OpenCV convention: BGR(A).
    order = ('bgr' if channels == 3 else 'bgra') if encoding[0].isdigit() else encoding.rstrip('0123456789')
    return cv2.cvtColor(np.ascontiguousarray(grey8), _COLOUR_TO_GRAY[order])


def compressed_to_numpy(msg):
    """sensor_msgs/CompressedImage (jpeg or png) -> (array, encoding); encoding is mono8, mono16,
    bgr8, bgr16, bgra8 or bgra16 as OpenCV decodes it."""
    buf = as_uint8(msg.data)
    if buf.size == 0:
        raise ConversionError(f'compressed image ({msg.format!r}) has no data')
    arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ConversionError(
            f'compressed image of format {msg.format!r} ({buf.size} bytes) could not be decoded')
    bits = {np.dtype(np.uint8): '8', np.dtype(np.uint16): '16'}.get(arr.dtype)
    if bits is None:
        raise ConversionError(f'compressed image decoded to unsupported dtype {arr.dtype}')
    if arr.ndim == 2:
        return arr, 'mono' + bits
    name = {1: 'mono', 3: 'bgr', 4: 'bgra'}.get(arr.shape[2])
    if name is None:
        raise ConversionError(f'compressed image decoded to {arr.shape[2]} channels')
    return (arr[:, :, 0] if name == 'mono' else arr), name + bits


def numpy_to_compressed(arr, fmt='jpeg', header=None, encoding='bgr8', quality=95, png_level=3,
                        format_style='simple'):
    """Image array -> sensor_msgs/CompressedImage (colour always compressed in BGR order).

    format_style 'simple' writes format 'jpeg' / 'png', which Foxglove understands and which
    image_transport reads as a bgr8/mono8 image; 'image_transport' writes
    compressed_image_transport's '<encoding>; jpeg compressed bgr8'.
    """
    if format_style not in ('simple', 'image_transport'):
        raise ConversionError(f"format_style must be 'simple' or 'image_transport', not {format_style!r}")
    fmt = str(fmt).lower()
    if fmt in ('jpg', 'jpeg'):
        fmt, ext, params = 'jpeg', '.jpg', [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    elif fmt == 'png':
        ext, params = '.png', [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)]
    else:
        raise ConversionError(f'unsupported compression format {fmt!r} (jpeg or png)')
    dtype, channels = encoding_info(encoding)
    arr = np.asarray(arr)
    if arr.ndim == 3 and channels == 1 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if (arr.ndim != (2 if channels == 1 else 3) or (channels > 1 and arr.shape[2] != channels)
            or arr.dtype != dtype):
        raise ConversionError(
            f'array of shape {arr.shape} and dtype {arr.dtype} does not fit encoding {encoding!r}')
    if dtype not in (np.dtype(np.uint8), np.dtype(np.uint16)) or channels == 2 \
            or encoding.startswith('bayer_'):
        raise ConversionError(f'encoding {encoding!r} cannot be compressed as {fmt}')
    if fmt == 'jpeg' and (dtype != np.uint8 or channels == 4):
        raise ConversionError(f'jpeg takes 8-bit mono or colour images, not {encoding!r}')
    if encoding.startswith('rgba'):
        arr, target = cv2.cvtColor(arr, cv2.COLOR_RGBA2BGRA), 'bgra'
    elif encoding.startswith('rgb'):
        arr, target = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR), 'bgr'
    else:
        target = {1: 'mono', 3: 'bgr', 4: 'bgra'}[channels]
    target += '8' if dtype == np.uint8 else '16'
    ok, encoded = cv2.imencode(ext, np.ascontiguousarray(arr), params)
    if not ok:
        raise ConversionError(f'OpenCV could not encode a {encoding!r} image as {fmt}')
    msg = CompressedImage()
    if header is not None:
        msg.header = header
    if format_style == 'simple':
        msg.format = fmt
    else:
        msg.format = f'{encoding}; {fmt} compressed' + ('' if channels == 1 else f' {target}')
    msg.data = to_byte_array(encoded)
    return msg
