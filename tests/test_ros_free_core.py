"""The science modules of every Python package import without rclpy (ROS-free core)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = ('bioplan_safety', 'bioplan_planner', 'bioplan_executor')
# A module is a ROS module when its own source imports rclpy, a message package or the ROS glue.
ROS_IMPORT = re.compile(r'^\s*(import|from)\s+(rclpy|bioplan_msgs|bioplan_safety\.ros_common|'
                        r'\w+_msgs|std_srvs|rosidl\w*|ament_index_python|mcap_ros2)\b', re.MULTILINE)


def _core_modules(package: str) -> list[str]:
    modules = []
    for path in sorted((SRC / package / package).rglob('*.py')):
        source = path.read_text()
        if ROS_IMPORT.search(source):
            continue
        relative = path.relative_to(SRC / package).with_suffix('')
        parts = list(relative.parts)
        if parts[-1] == '__init__':
            parts = parts[:-1]
        modules.append('.'.join(parts))
    return modules


@pytest.mark.parametrize('package', PACKAGES)
def test_core_modules_import_without_rclpy(package):
    modules = _core_modules(package)
    assert modules, f'{package} has no ROS-free module'
    # Block rclpy and every ROS python package so a transitive import fails loudly.
    script = (
        'import sys\n'
        'for name in ("rclpy", "bioplan_msgs", "rosidl_runtime_py", "std_msgs", "geometry_msgs"):\n'
        '    sys.modules[name] = None\n'
        f'import importlib\n'
        f'for m in {modules!r}:\n'
        f'    importlib.import_module(m)\n'
        'print("ok")\n')
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=120, cwd=SRC / package)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith('ok')
