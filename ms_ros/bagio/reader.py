"""Read any bag (rosbag2 directory with mcap or sqlite3, a bare .mcap, a ROS 1 .bag) as raw CDR.

rosbags.highlevel.AnyReader opens all three; ROS 1 payloads are converted to
CDR at the byte level (the ROS 1 Header's `seq` is dropped) so that every
consumer sees exactly what a ROS 2 subscriber would.
"""
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.typesys import Stores, get_typestore

IMAGE_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')


class BagError(Exception):
    """A bag cannot be opened or read; the text is one line naming the bag and the problem."""


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    # rosbags Qos profiles the recorder saw offered (empty for ROS 1 / unknown).
    qos: list = field(default_factory=list)
    latched: bool = False


def _one_line(err, limit=160):
    text = ' '.join(str(a) for a in getattr(err, 'args', ()) if a) or type(err).__name__
    text = ' '.join(text.split())
    # Decoders quote the offending bytes: random data must not fill the user's terminal.
    return text if len(text) <= limit else text[:limit - 3] + '...'


class BagReader:
    """Open a bag for raw reading; iterate (topic, msgtype, timestamp_ns, cdr_bytes) in time order."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f'{self.path}: no such file or directory')
        if self.path.is_dir() and not (self.path / 'metadata.yaml').exists():
            mcaps = sorted(self.path.glob('*.mcap'))
            # A directory holding one .mcap without metadata.yaml (e.g. copied by hand).
            if len(mcaps) == 1:
                self.path = mcaps[0]
            else:
                raise BagError(f'{self.path}: not a rosbag2 directory (no metadata.yaml)')
        try:
            self._reader = AnyReader([self.path])
            self._reader.open()
        except (AnyReaderError, FileNotFoundError, OSError, ValueError, KeyError, EOFError) as err:
            text = _one_line(err)
            if 'end magic' in text:  # mcap files end with a footer and a magic: cut short
                text = f'truncated or incomplete file ({text})'
            raise BagError(f'{self.path}: cannot read bag: {text}') from None
        except Exception as err:  # the storage plugins raise assorted errors on corrupt files
            raise BagError(f'{self.path}: cannot read bag: {type(err).__name__}: '
                           f'{_one_line(err)}') from None
        self.is_ros1 = not self._reader.is2
        self._converters = {}
        if self.is_ros1:
            self._cdr_store = get_typestore(Stores.EMPTY)
            header = get_typestore(Stores.ROS2_JAZZY).fielddefs['std_msgs/msg/Header']
            self._cdr_store.register({**self._reader.typestore.fielddefs,
                                      'std_msgs/msg/Header': header})
        self.topics = {}
        for conn in self._reader.connections:
            qos, latched = [], False
            if isinstance(conn.ext, ConnectionExtRosbag2):
                qos = list(conn.ext.offered_qos_profiles or [])
                latched = any(getattr(q.durability, 'name', '') == 'TRANSIENT_LOCAL' for q in qos)
            else:
                latched = bool(getattr(conn.ext, 'latching', 0))
            info = self.topics.get(conn.topic)
            if info is None:
                self.topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, conn.msgcount,
                                                    qos, latched)
            else:
                info.count += conn.msgcount

    @property
    def start_ns(self):
        return int(self._reader.start_time)

    @property
    def end_ns(self):
        return int(self._reader.end_time)

    @property
    def message_count(self):
        return sum(t.count for t in self.topics.values())

    def image_topic(self, preferred=None):
        """(name, msgtype) of the image topic: preferred if given, else raw before compressed."""
        if preferred:
            info = self.topics.get(preferred)
            if info is None:
                raise BagError(f'{self.path}: no topic {preferred} '
                               f'(topics: {", ".join(sorted(self.topics)) or "none"})')
            if info.msgtype not in IMAGE_TYPES:
                raise BagError(f'{self.path}: topic {preferred} is {info.msgtype}, not an image')
            return info.name, info.msgtype
        for msgtype in IMAGE_TYPES:
            names = sorted(n for n, t in self.topics.items()
                           if t.msgtype == msgtype and t.count and not n.startswith('/ground_truth'))
            if names:
                # The camera's stream over any debug or overlay image.
                names.sort(key=lambda n: (not n.startswith('/camera'), n))
                return names[0], msgtype
        raise BagError(f'{self.path}: no image topic (sensor_msgs/Image or CompressedImage)')

    def _to_cdr(self, conn, raw):
        if not self.is_ros1:
            return bytes(raw)
        conv = self._converters.get(conn.msgtype)
        if conv is None:
            store, typename = self._cdr_store, conn.msgtype

            def conv(data):
                return bytes(store.ros1_to_cdr(data, typename))
            self._converters[conn.msgtype] = conv
        return conv(raw)

    def messages(self, topics=None):
        """Yield (topic, msgtype, timestamp_ns, cdr bytes) in time order; BagError if the file breaks."""
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        try:
            for conn, timestamp, raw in self._reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, int(timestamp), self._to_cdr(conn, raw)
        except Exception as err:  # truncated chunks, bad CRCs, broken ROS 1 records
            raise BagError(f'{self.path}: bag is damaged: {type(err).__name__}: '
                           f'{_one_line(err)}') from None

    def close(self):
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def open_bag(path):
    """BagReader for path (rosbag2 dir, .mcap, .db3 dir, or ROS 1 .bag); raises BagError."""
    return BagReader(path)
