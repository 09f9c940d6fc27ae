"""rclpy nodes: thin shells around core/ and tracking/."""
