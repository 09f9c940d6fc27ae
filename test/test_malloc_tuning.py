"""malloc_tuning: image-sized buffers come from the heap once ms_ros is imported, and users' own
glibc settings win."""
import os
import subprocess
import sys

import pytest

from ms_ros.malloc_tuning import reuse_freed_memory

# A fresh interpreter imports ms_ros, allocates 4 MB and prints how many chunks glibc mmapped for it
# (mallinfo2's hblks: 1 for a fresh mmap, 0 for a chunk served from the heap).
_PROBE = """
import ctypes
import ms_ros
class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ('arena', 'ordblks', 'smblks', 'hblks', 'hblkhd',
                                                 'usmblks', 'fsmblks', 'uordblks', 'fordblks', 'keepcost')]
info = ctypes.CDLL(None).mallinfo2
info.restype = Info
before = info().hblks
buf = ctypes.create_string_buffer(4 << 20)
print(info().hblks - before)
"""


def _mmapped_chunks(**env):
    base = {k: v for k, v in os.environ.items() if not k.startswith(('MALLOC_', 'MS_ROS_MALLOC'))}
    out = subprocess.run([sys.executable, '-c', _PROBE], env={**base, **env}, capture_output=True,
                         text=True, check=True)
    return int(out.stdout)


def _has_mallinfo2():
    import ctypes
    try:
        ctypes.CDLL(None).mallinfo2
    except (OSError, AttributeError):
        return False
    return True


@pytest.mark.skipif(not sys.platform.startswith('linux') or not _has_mallinfo2(),
                    reason='needs glibc >= 2.33')
def test_image_sized_buffers_come_from_the_heap_unless_turned_off():
    assert _mmapped_chunks() == 0
    assert _mmapped_chunks(MS_ROS_MALLOC_TUNING='0') == 1
    # A user's own threshold is kept: 1 MB, so the 4 MB buffer is mmapped again.
    assert _mmapped_chunks(MALLOC_MMAP_THRESHOLD_=str(1 << 20)) == 1


def test_user_settings_and_the_switch_leave_malloc_alone():
    assert not reuse_freed_memory({'MS_ROS_MALLOC_TUNING': '0'})
    assert not reuse_freed_memory({'MALLOC_TRIM_THRESHOLD_': '1000000'})
    assert not reuse_freed_memory({'GLIBC_TUNABLES': 'glibc.malloc.mmap_threshold=4096'})
