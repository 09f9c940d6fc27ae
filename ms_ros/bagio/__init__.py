"""rosbag2 / mcap / ROS 1 bag reading and writing."""
