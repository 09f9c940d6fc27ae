"""numpy <-> ROS message conversions. No node code lives here."""
from msg_conversions.errors import ConversionError  # noqa: F401
