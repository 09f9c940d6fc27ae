"""Keep freed image-sized buffers in the process for reuse instead of handing them back to the OS.

glibc serves an allocation above its mmap threshold (128 kB, raised on the fly) with fresh pages
from the kernel and returns them on free; it also trims the heap's free top back to the kernel.
Every 640x480 image and every float map OpenCV builds from it is such a buffer, so each frame
paid for thousands of page faults, and on the virtual machines here a page fault is dear: the
Shi-Tomasi corner map (cv2.cornerMinEigenVal) of one frame took 7-8 ms this way, 1.5-2 ms with
the buffers reused, and the whole KLT step 16.5 ms against 11 (transparent 46, one thread).

Fixing both thresholds (which also turns glibc's dynamic adjustment off) keeps up to
TRIM_THRESHOLD of freed memory in the heap: resident memory stays at its peak instead of
breathing (the peak itself did not move: ms-replay of transparent 46, 212 MB either way). A
user who sets glibc's own variables (MALLOC_MMAP_THRESHOLD_, MALLOC_TRIM_THRESHOLD_,
MALLOC_TOP_PAD_, or the GLIBC_TUNABLES malloc ones) keeps them; MS_ROS_MALLOC_TUNING=0 turns
this off. No library does this (it is one mallopt(3) call per setting); outside glibc it does
nothing.
"""
import ctypes
import os

MMAP_THRESHOLD = 32 << 20      # bytes: larger allocations (whole windows of frames) still mmap
TRIM_THRESHOLD = 128 << 20     # bytes of free heap top kept before it is given back
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3     # <malloc.h>
_USER_SETTINGS = ('MALLOC_MMAP_THRESHOLD_', 'MALLOC_TRIM_THRESHOLD_', 'MALLOC_TOP_PAD_')


def reuse_freed_memory(environ=os.environ):
    """Set glibc's mmap and trim thresholds for this process; True when they were set."""
    if environ.get('MS_ROS_MALLOC_TUNING', '1') == '0':
        return False
    if any(v in environ for v in _USER_SETTINGS) or 'glibc.malloc' in environ.get('GLIBC_TUNABLES', ''):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):     # not glibc (musl, macOS): nothing to tune
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) & bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
