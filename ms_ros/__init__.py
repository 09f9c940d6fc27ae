"""ms_ros: online multibody motion segmentation for ROS 2."""
