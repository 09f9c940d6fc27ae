"""Deterministic rosbag2 writer (metadata.yaml + one .mcap) on top of rosbags.

Messages arrive already CDR-serialized (rclpy.serialization.serialize_message),
which is exactly the payload rosbag2 stores. The output holds no wall-clock
field, and rclpy leaves CDR alignment padding uninitialised (stray heap bytes),
so by default each message is re-encoded once through rosbags' serializer,
which zero-fills padding: the same messages then give the same bag bytes.
"""
import functools
import threading
from pathlib import Path

try:
    from compression import zstd
except ImportError:  # Python < 3.14: the backport rosbags itself depends on
    from backports import zstd

from rosbags.interfaces import (
    Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore

# rclcpp's "infinite" duration as rosbag2 Jazzy records it in offered_qos_profiles.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)

SENSOR_DATA_QOS = Qos(
    history=QosHistory.KEEP_LAST, depth=5,
    reliability=QosReliability.BEST_EFFORT, durability=QosDurability.VOLATILE,
    deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)
RELIABLE_QOS = SENSOR_DATA_QOS._replace(depth=10, reliability=QosReliability.RELIABLE)

# Types recorded with the sensor-data profile by default (DESIGN.md: images use it).
_SENSOR_TYPES = {'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'}

_QOS_ENUMS = {'history': QosHistory, 'reliability': QosReliability,
              'durability': QosDurability, 'liveliness': QosLiveliness}
_QOS_TIMES = ('deadline', 'lifespan', 'liveliness_lease_duration')

_TYPESTORE = None


def _typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def preload_typestore():
    """Build the ROS 2 Jazzy typestore in a daemon thread now (importing it takes ~0.1 s)."""
    threading.Thread(target=_typestore, name='ms_ros_typestore', daemon=True).start()


def normalise_msgtype(msgtype):
    """'pkg/Type', 'sensor_msgs/msg/Image' or the rclpy class -> 'pkg/msg/Type'."""
    if not isinstance(msgtype, str):
        package = msgtype.__module__.split('.')[0]
        return f'{package}/msg/{msgtype.__name__}'
    parts = msgtype.replace('.', '/').split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a ROS message type name: {msgtype!r}')
    return '/'.join(parts)


def _qos_from_dict(d):
    """One profile in rosbag2's offered_qos_profiles YAML layout -> rosbags Qos."""
    fields = dict(RELIABLE_QOS._asdict())
    for key, value in d.items():
        if key in _QOS_ENUMS:
            fields[key] = (_QOS_ENUMS[key][value.upper()] if isinstance(value, str)
                           else _QOS_ENUMS[key](value))
        elif key in _QOS_TIMES:
            fields[key] = QosTime(int(value['sec']), int(value['nsec']))
        elif key in fields:
            fields[key] = value
        else:
            raise ValueError(f'unknown QoS field {key!r}')
    return Qos(**fields)


def qos_profiles(spec, msgtype):
    """None (by type), 'sensor_data', 'reliable', a Qos, a dict or a list of them -> [Qos]."""
    if spec is None:
        spec = 'sensor_data' if msgtype in _SENSOR_TYPES else 'reliable'
    if isinstance(spec, (str, Qos, dict)):
        spec = [spec]
    named = {'sensor_data': SENSOR_DATA_QOS, 'reliable': RELIABLE_QOS}
    out = []
    for item in spec:
        if isinstance(item, str):
            if item not in named:
                raise ValueError(f'unknown QoS profile name {item!r} (use {sorted(named)})')
            out.append(named[item])
        elif isinstance(item, Qos):
            out.append(item)
        else:
            out.append(_qos_from_dict(item))
    return out


class BagWriter:
    """Context manager writing a rosbag2 directory with one mcap file.

    `compression='zstd'` compresses mcap chunks (deterministic); None stores them raw.
    `compression_level` is the zstd level (None: rosbags' default, 3; 19 for committed bags).
    `canonical_cdr` zero-fills CDR padding (see the module docstring); False stores bytes as given.
    """

    def __init__(self, path, storage='mcap', compression='zstd', compression_level=None,
                 canonical_cdr=True):
        if storage != 'mcap':
            raise ValueError(f'unsupported storage {storage!r}: only mcap is written')
        if compression not in (None, 'zstd'):
            raise ValueError(f'unsupported compression {compression!r}: use zstd or None')
        self.path = Path(path)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == 'zstd':
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._level = None if compression is None else compression_level
        self._canonical = bool(canonical_cdr)
        self._topics = {}
        self._open = False

    def open(self):
        self._writer.open()
        self._open = True
        if self._level is not None:
            # rosbags has no level setting; its mcap storage calls this one hook per chunk.
            self._writer.storage.compressor = functools.partial(
                zstd.compress, level=int(self._level))
        return self

    def close(self):
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self):
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._open = False
            self._writer.abort()
        return False

    @property
    def mcap_path(self):
        """The single storage file inside the bag directory."""
        return self.path / f'{self.path.name}.mcap'

    def set_custom_data(self, key, value):
        """A string key/value pair in metadata.yaml's custom_data (provenance, not time)."""
        self._writer.set_custom_data(str(key), str(value))

    def add_topic(self, name, msgtype, offered_qos_profiles=None):
        """Register a topic; returns the handle to pass to write()."""
        if name in self._topics:
            raise ValueError(f'topic {name} added twice')
        msgtype = normalise_msgtype(msgtype)
        conn = self._writer.add_connection(
            name, msgtype, typestore=_typestore(),
            offered_qos_profiles=qos_profiles(offered_qos_profiles, msgtype))
        self._topics[name] = conn
        return conn

    def write(self, topic_or_handle, timestamp_ns, serialized):
        """Append one CDR-serialized message at the given receive time (ns)."""
        conn = topic_or_handle
        if isinstance(conn, str):
            if conn not in self._topics:
                raise KeyError(f'topic {conn} was not added')
            conn = self._topics[conn]
        data = bytes(serialized)
        if self._canonical:
            store = _typestore()
            data = bytes(store.serialize_cdr(store.deserialize_cdr(data, conn.msgtype),
                                             conn.msgtype))
        self._writer.write(conn, int(timestamp_ns), data)
