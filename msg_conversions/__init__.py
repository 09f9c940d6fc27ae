"""numpy <-> ROS message conversions. No node code lives here."""
