"""The core and the simulator import without ROS: no rclpy, no message packages."""

from __future__ import annotations

import subprocess
import sys

CORE_MODULES = [
    'config', 'errors', 'explorer', 'follower', 'frontiers', 'geometry', 'grid', 'iekf',
    'odometry', 'planning', 'scan', 'scan_matching', 'strategies', 'tree',
]

PROBE = """
import builtins, sys
real_import = builtins.__import__
ROS = ('rclpy', 'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'visualization_msgs', 'std_msgs',
       'std_srvs', 'builtin_interfaces', 'rosidl_runtime_py')
def guarded(name, *args, **kwargs):
    if name.split('.')[0] in ROS:
        raise ImportError('ROS import in the core: ' + name)
    return real_import(name, *args, **kwargs)
builtins.__import__ = guarded
import importlib
for mod in sys.argv[1:]:
    importlib.import_module(mod)
print('ok')
"""


def test_core_and_sim_import_without_ros() -> None:
    modules = [f'frontier_tree_explorer.core.{m}' for m in CORE_MODULES] + [
        'frontier_tree_explorer.sim.world', 'frontier_tree_explorer.sim.maps',
        'frontier_tree_explorer.sim.metrics', 'frontier_tree_explorer.sim.runner',
    ]
    out = subprocess.run(
        [sys.executable, '-c', PROBE, *modules], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'ok'


def test_the_probe_catches_a_ros_import() -> None:
    out = subprocess.run(
        [sys.executable, '-c', PROBE, 'rclpy'], capture_output=True, text=True, check=False
    )
    assert out.returncode != 0
    assert 'ROS import in the core' in out.stderr
