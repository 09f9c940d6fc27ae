"""Pure numpy/scipy segmentation math. Nothing below this package imports rclpy."""
