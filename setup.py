"""ament_python package that also installs with plain `pip install .`."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ms_ros'


def _tree_data_files(folder):
    """(share/ms_ros/<dir>, [files]) for every directory under folder, keeping the tree."""
    entries = []
    for dirpath, _, filenames in sorted(os.walk(folder)):
        files = [os.path.join(dirpath, f) for f in sorted(filenames)]
        if files:
            entries.append((os.path.join('share', PACKAGE, dirpath), files))
    return entries


# Runtime dependencies; exact pins live in requirements.txt (the one place).
INSTALL_REQUIRES = [
    'ros-jazzy-rclpy',
    'ros-jazzy-common-interfaces',
    'ros-jazzy-rmw-fastrtps-cpp',
    'numpy',
    'scipy',
    'opencv-python-headless',
    'mcap',
    'mcap-ros2-support',
    'rosbags',
    'PyYAML',
    'threadpoolctl',  # the nodes' blas_threads parameter
    'matplotlib',  # the demo's and the benchmark's pictures
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['ms_ros', 'ms_ros.*', 'msg_conversions', 'msg_conversions.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
    ] + _tree_data_files('bags'),
    include_package_data=True,
    install_requires=INSTALL_REQUIRES,
    extras_require={'test': ['pytest', 'hypothesis']},
    zip_safe=False,
    maintainer='ms_ros developers',
    maintainer_email='ms_ros@example.com',
    description='Online multibody motion segmentation for ROS 2',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            # batch tools (DESIGN.md)
            'ms-segment = ms_ros.cli.segment:main',
            'ms-benchmark = ms_ros.cli.benchmark:main',
            'ms-synth = ms_ros.cli.synth:main',
            'ms-replay = ms_ros.cli.replay:main',
            'ms-pipeline = ms_ros.cli.pipeline:main',
            'ms-bench = ms_ros.cli.bench:main',
            'ms-demo = ms_ros.cli.demo:main',
            # nodes, `ros2 run ms_ros <name>` style
            'tracker_node = ms_ros.nodes.tracker_node:main',
            'segmentation_node = ms_ros.nodes.segmentation_node:main',
            'bag_player = ms_ros.nodes.bag_player:main',
            'bag_recorder = ms_ros.nodes.bag_recorder:main',
        ],
    },
)
