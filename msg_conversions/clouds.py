"""sensor_msgs/PointCloud2 <-> numpy structured arrays: the /features and label clouds of DESIGN.md."""
import sys

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from msg_conversions._buffer import as_uint8, to_byte_array
from msg_conversions.errors import ConversionError

FEATURE_DTYPE = np.dtype([('id', '<u4'), ('u', '<f4'), ('v', '<f4'), ('sigma', '<f4')])
LABEL_DTYPE = np.dtype([('id', '<u4'), ('u', '<f4'), ('v', '<f4'), ('label', '<i4')])

_DATATYPE_TO_BASE = {
    PointField.INT8: 'i1', PointField.UINT8: 'u1', PointField.INT16: 'i2', PointField.UINT16: 'u2',
    PointField.INT32: 'i4', PointField.UINT32: 'u4', PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8',
}
_BASE_TO_DATATYPE = {np.dtype(b).str[1:]: d for d, b in _DATATYPE_TO_BASE.items()}
DATATYPE_NAMES = {
    PointField.INT8: 'INT8', PointField.UINT8: 'UINT8', PointField.INT16: 'INT16',
    PointField.UINT16: 'UINT16', PointField.INT32: 'INT32', PointField.UINT32: 'UINT32',
    PointField.FLOAT32: 'FLOAT32', PointField.FLOAT64: 'FLOAT64',
}
_NATIVE_BIG = sys.byteorder == 'big'


def _field_datatype(name, base):
    """PointField datatype and count of one numpy field type (scalar or fixed-size subarray)."""
    count = 1
    if base.subdtype is not None:
        base, shape = base.subdtype
        count = int(np.prod(shape))
    key = base.str[1:]
    if base.names is not None or key not in _BASE_TO_DATATYPE:
        raise ConversionError(f'field {name!r} of type {base} has no PointField datatype')
    return _BASE_TO_DATATYPE[key], count


def structured_to_cloud(arr, header=None):
    """Structured array (N,) or (H,W) -> PointCloud2 with one PointField per dtype field, little-endian."""
    arr = np.asarray(arr)
    if arr.dtype.names is None:
        raise ConversionError(f'a structured array is needed for a PointCloud2, not dtype {arr.dtype}')
    if arr.ndim not in (1, 2):
        raise ConversionError(f'point arrays are (N,) or (H, W), not shape {arr.shape}')
    dtype = arr.dtype.newbyteorder('<')
    arr = np.ascontiguousarray(arr, dtype=dtype)
    fields = []
    for name in dtype.names:
        ftype, offset = dtype.fields[name][:2]
        datatype, count = _field_datatype(name, ftype)
        fields.append(PointField(name=name, offset=int(offset), datatype=datatype, count=count))
    msg = PointCloud2()
    if header is not None:
        msg.header = header
    msg.height, msg.width = (1, arr.shape[0]) if arr.ndim == 1 else arr.shape
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = dtype.itemsize
    msg.row_step = dtype.itemsize * msg.width
    msg.data = to_byte_array(arr)
    msg.is_dense = True
    return msg


def _cloud_layout(msg):
    """Validate the PointCloud2 size fields; returns (height, width, point_step, row_step)."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    if row_step < point_step * width:
        raise ConversionError(
            f'PointCloud2 row_step {row_step} is smaller than width {width} x point_step {point_step}')
    size = as_uint8(msg.data).size
    if size != row_step * height:
        raise ConversionError(
            f'PointCloud2 data has {size} bytes, expected row_step {row_step} x height {height} '
            f'= {row_step * height}')
    return height, width, point_step, row_step


def cloud_to_structured(msg, dtype):
    """PointCloud2 -> structured array of `dtype` (fields by name, any order, offsets, padding, endianness).

    (N,) when height is 1, else (H, W). ConversionError names the first mismatch.
    """
    dtype = np.dtype(dtype)
    height, width, point_step, row_step = _cloud_layout(msg)
    by_name = {}
    for f in msg.fields:
        if f.name in by_name:
            raise ConversionError(f'PointCloud2 has field {f.name!r} twice')
        by_name[f.name] = f
    endian = '>' if msg.is_bigendian else '<'
    names, formats, offsets = [], [], []
    for name in dtype.names:
        field = by_name.get(name)
        if field is None:
            raise ConversionError(
                f'PointCloud2 has no field {name!r} (fields: {", ".join(by_name) or "none"})')
        want_type, want_count = _field_datatype(name, dtype.fields[name][0])
        if field.datatype != want_type:
            got = DATATYPE_NAMES.get(field.datatype, str(field.datatype))
            raise ConversionError(
                f'PointCloud2 field {name!r} has datatype {got}, expected {DATATYPE_NAMES[want_type]}')
        if field.count != want_count:
            raise ConversionError(
                f'PointCloud2 field {name!r} has count {field.count}, expected {want_count}')
        src = np.dtype(dtype.fields[name][0]).newbyteorder(endian)
        if field.offset + src.itemsize > point_step:
            raise ConversionError(
                f'PointCloud2 field {name!r} at offset {field.offset} overruns point_step {point_step}')
        names.append(name)
        formats.append(src)
        offsets.append(int(field.offset))
    src_dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                          'itemsize': point_step})
    buf = as_uint8(msg.data)
    if height * width == 0:
        return np.zeros((width,) if height == 1 else (height, width), dtype)
    src = np.ndarray((height, width), src_dtype, buffer=buf, strides=(row_step, point_step))
    out = np.empty((height, width), dtype)
    for name in names:
        out[name] = src[name]
    return out[0] if height == 1 else out


def _canonical(arr, dtype):
    """Copy arr's fields (any order, endianness, extra fields) into a packed array of dtype."""
    arr = np.asarray(arr)
    if arr.dtype.names is None:
        raise ConversionError(f'a structured array with fields {dtype.names} is needed, not {arr.dtype}')
    missing = [n for n in dtype.names if n not in arr.dtype.names]
    if missing:
        raise ConversionError(
            f'point array lacks field(s) {", ".join(missing)} (has {", ".join(arr.dtype.names)})')
    if arr.dtype == dtype:
        return arr.reshape(-1)
    out = np.empty(arr.size, dtype)
    for name in dtype.names:
        try:
            out[name] = arr[name].reshape(-1).astype(dtype.fields[name][0], casting='same_kind')
        except TypeError as exc:
            raise ConversionError(f'point field {name!r}: {exc}') from None
    return out


def features_to_cloud(arr_structured, header=None):
    """Feature array (fields id, u, v, sigma) -> the /features PointCloud2 (height 1)."""
    return structured_to_cloud(_canonical(arr_structured, FEATURE_DTYPE), header)


def cloud_to_features(msg):
    """/features PointCloud2 -> (N,) FEATURE_DTYPE array."""
    return cloud_to_structured(msg, FEATURE_DTYPE).reshape(-1)


def labels_to_cloud(arr_structured, header=None):
    """Label array (fields id, u, v, label) -> the /segmentation/labels PointCloud2 (height 1)."""
    return structured_to_cloud(_canonical(arr_structured, LABEL_DTYPE), header)


def cloud_to_labels(msg):
    """/segmentation/labels PointCloud2 -> (N,) LABEL_DTYPE array."""
    return cloud_to_structured(msg, LABEL_DTYPE).reshape(-1)


def make_features(ids, uv, sigma=None):
    """(N,) ids, (N,2) pixels and optional (N,) sigma -> FEATURE_DTYPE array (sigma NaN when unknown)."""
    uv = np.asarray(uv, dtype=np.float32).reshape(-1, 2)
    out = np.empty(len(uv), FEATURE_DTYPE)
    out['id'], out['u'], out['v'] = ids, uv[:, 0], uv[:, 1]
    out['sigma'] = np.nan if sigma is None else sigma
    return out


def make_labels(ids, uv, labels):
    """(N,) ids, (N,2) pixels and (N,) labels -> LABEL_DTYPE array."""
    uv = np.asarray(uv, dtype=np.float32).reshape(-1, 2)
    out = np.empty(len(uv), LABEL_DTYPE)
    out['id'], out['u'], out['v'], out['label'] = ids, uv[:, 0], uv[:, 1], labels
    return out
