"""ms_ros: online multibody motion segmentation for ROS 2."""
import os

# Windows are small (hundreds of trajectories): BLAS thread start-up costs more
# than it saves, and on a 2-core robot the tracker and segmenter want one core
# each. Users who want threads set the variable themselves before starting.
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

# Image-sized buffers are reused instead of faulted in afresh every frame (malloc_tuning.py).
from ms_ros.malloc_tuning import reuse_freed_memory  # noqa: E402

reuse_freed_memory()
