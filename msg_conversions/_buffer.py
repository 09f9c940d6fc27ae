"""Byte-buffer helpers shared by the image and cloud conversions."""
import array

import numpy as np


def as_uint8(data):
    """View a message's uint8[] field as a flat np.uint8 array without copying where possible.

    rclpy hands out array.array('B'); rosbags numpy arrays; mcap-ros2 bytes; some callers lists.
    """
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else data.reshape(-1)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def to_byte_array(arr):
    """array.array('B') holding arr's bytes: the message setter keeps it as is (one memcpy, no checks)."""
    out = array.array('B')
    arr = np.ascontiguousarray(arr)
    if arr.size:
        out.frombytes(arr.reshape(-1).view(np.uint8))
    return out
