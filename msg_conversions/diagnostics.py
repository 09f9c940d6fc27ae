"""diagnostic_msgs/DiagnosticStatus and DiagnosticArray helpers."""
import numbers

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from msg_conversions.errors import ConversionError

LEVELS = {'OK': 0, 'WARN': 1, 'ERROR': 2, 'STALE': 3}
LEVEL_NAMES = {v: k for k, v in LEVELS.items()}


def _level_byte(level):
    """0..3, 'OK'/'WARN'/'ERROR'/'STALE' or a one-byte bytes -> the byte DiagnosticStatus.level holds."""
    value = level
    if isinstance(level, (bytes, bytearray)):
        value = level[0] if len(level) == 1 else -1
    elif isinstance(level, str):
        value = LEVELS.get(level.upper(), -1)
    if isinstance(value, bool) or value not in LEVEL_NAMES:
        raise ConversionError(f'diagnostic level {level!r} is not one of OK/WARN/ERROR/STALE (0..3)')
    return bytes([int(value)])


def _format_value(value):
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    return f'{float(value):.6g}'


def make_status(name, hardware_id, level, message, values=None):
    """DiagnosticStatus; level is 0..3 or 'OK'/'WARN'/'ERROR'/'STALE'; floats written with 6 digits."""
    return DiagnosticStatus(
        level=_level_byte(level), name=str(name), message=str(message), hardware_id=str(hardware_id),
        values=[KeyValue(key=str(k), value=_format_value(v)) for k, v in (values or {}).items()])


def make_array(statuses, header=None):
    """DiagnosticArray of the given statuses."""
    msg = DiagnosticArray(status=list(statuses))
    if header is not None:
        msg.header = header
    return msg


def status_level(status):
    """DiagnosticStatus -> int level 0..3."""
    return status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)


def status_values(status):
    """DiagnosticStatus -> {key: value string}."""
    return {kv.key: kv.value for kv in status.values}
