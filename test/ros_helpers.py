"""Helpers shared by the tests that spin real rclpy nodes."""
import time


def spin_until(executor, condition, timeout=10.0, step=0.01):
    """Spin executor until condition() holds or timeout seconds pass; the final condition()."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=step)
    return condition()
