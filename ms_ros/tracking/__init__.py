"""KLT feature tracking as plain classes (OpenCV, no rclpy)."""
