"""builtin_interfaces/Time and std_msgs/Header helpers; stamps are int nanoseconds everywhere else."""
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from msg_conversions.errors import ConversionError

_NS = 1_000_000_000


def stamp_to_ns(stamp):
    """builtin_interfaces/Time, a Header or an rclpy.time.Time -> int nanoseconds."""
    if hasattr(stamp, 'nanoseconds'):
        return int(stamp.nanoseconds)
    stamp = getattr(stamp, 'stamp', stamp)
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def ns_to_stamp(ns):
    """int nanoseconds -> builtin_interfaces/Time (sec is int32, nanosec in [0, 1e9))."""
    sec, nanosec = divmod(int(ns), _NS)
    if not -2**31 <= sec < 2**31:
        raise ConversionError(f'time {ns} ns does not fit builtin_interfaces/Time (int32 seconds)')
    return Time(sec=sec, nanosec=nanosec)


def make_header(stamp_ns, frame_id=''):
    """std_msgs/Header from int nanoseconds (or a builtin_interfaces/Time) and a frame id."""
    stamp = stamp_ns if isinstance(stamp_ns, Time) else ns_to_stamp(stamp_ns)
    return Header(stamp=stamp, frame_id=str(frame_id))
