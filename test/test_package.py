"""The package installs as an ament_python package and a pip package alike."""
import importlib
import xml.etree.ElementTree as ET

from ms_ros.core import registry


def test_package_xml_declares_runtime_dependencies(repo_root):
    root = ET.parse(repo_root / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.text for e in root.iter('exec_depend')}
    for dep in ('rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'visualization_msgs',
                'diagnostic_msgs', 'rosgraph_msgs', 'python3-numpy', 'python3-scipy',
                'python3-opencv'):
        assert dep in deps, dep


def test_resource_marker_exists(repo_root):
    assert (repo_root / 'resource' / 'ms_ros').is_file()


def test_core_does_not_import_rclpy(repo_root):
    for path in (repo_root / 'ms_ros' / 'core').rglob('*.py'):
        text = path.read_text()
        assert 'import rclpy' not in text and 'from rclpy' not in text, path


def test_registry_rejects_unknown_method():
    try:
        registry.segmenter_class('nope')
    except ValueError as err:
        assert 'unknown method' in str(err) and 'sim' in str(err)
    else:
        raise AssertionError('expected ValueError')


def test_rclpy_and_messages_import():
    for name in ('rclpy', 'sensor_msgs.msg', 'geometry_msgs.msg', 'visualization_msgs.msg',
                 'diagnostic_msgs.msg', 'rosgraph_msgs.msg'):
        importlib.import_module(name)
