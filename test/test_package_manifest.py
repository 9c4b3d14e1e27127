"""
Tests that package.xml declares every ROS package the code imports.

package.xml declares every ROS package the code imports (a rosdep install from it must
give a working package): the message packages are read from the source's own imports.
"""
import ast
import xml.etree.ElementTree as ElementTree
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _ros_imports() -> set:
    """
    Return the top-level ROS packages imported anywhere in mvee_avoidance/.

    Top-level packages imported as ``<pkg>.msg`` / ``<pkg>.srv`` / ``<pkg>.action``, plus
    the ROS client libraries, anywhere in mvee_avoidance/.
    """
    found = set()
    for path in (ROOT / 'mvee_avoidance').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), str(path))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            for name in names:
                parts = name.split('.')
                if len(parts) > 1 and parts[1] in ('msg', 'srv', 'action'):
                    found.add(parts[0])
                elif parts[0] in ('rclpy', 'tf2_ros', 'message_filters'):
                    found.add(parts[0])
    return found


def test_package_xml_declares_every_ros_package_the_code_imports():
    manifest = ElementTree.parse(ROOT / 'package.xml').getroot()
    declared = {e.text.strip() for tag in ('depend', 'exec_depend') for e in manifest.iter(tag)}
    imported = _ros_imports()
    assert {'rclpy', 'sensor_msgs', 'diagnostic_msgs'} <= imported     # the scan does find them
    assert sorted(imported - declared) == []
