"""Shared pytest fixtures and hermetic ROS settings for every test process."""
import os
import pathlib

import pytest

# One BLAS thread, as in the nodes (see ms_ros/__init__.py); set before numpy loads.
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')
# Keep DDS traffic on this host and out of other test runs' way.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

REPO = pathlib.Path(__file__).resolve().parent.parent
HOPKINS_DIR = pathlib.Path(os.environ.get(
    'MS_ROS_HOPKINS_DIR', REPO.parent / 'shared' / 'data' / 'hopkins155-dev'))


@pytest.fixture(scope='session')
def hopkins_dir():
    """The Hopkins155 development half; the test skips where it is absent."""
    if not HOPKINS_DIR.is_dir() or not any(HOPKINS_DIR.glob('*_truth.mat')):
        pytest.skip(f'Hopkins155 data not found at {HOPKINS_DIR}')
    return HOPKINS_DIR


@pytest.fixture(scope='session')
def repo_root():
    return REPO


@pytest.fixture
def ctx():
    """A private rclpy Context for one test, shut down after it."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()
