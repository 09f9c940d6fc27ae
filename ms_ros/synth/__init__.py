"""Synthetic scenes: geometry, rendering, ground truth."""
