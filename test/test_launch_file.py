"""launch/ev_sim.launch.py, read without launch_ros (not installable from PyPI): its arguments and nodes.

The file is exercised for real by ``ros2 launch`` users; here it must declare the issue's launch
arguments, start only executables that setup.py installs, and load the installed params file.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / 'launch' / 'ev_sim.launch.py'


def _module() -> ast.Module:
    return ast.parse(LAUNCH.read_text())


def _constant(name: str):
    for node in _module().body:
        if isinstance(node, ast.Assign) and any(getattr(t, 'id', None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f'{name} not found in {LAUNCH.name}')


def test_declares_the_issue_launch_arguments():
    names = [a[0] for a in _constant('ARGUMENTS')]
    for required in ('vehicle', 'cycle', 'soh', 'ambient', 'use_sim_time', 'rate'):
        assert required in names
    assert len(names) == len(set(names))


def test_starts_installed_executables_with_the_params_file():
    setup = (REPO / 'setup.py').read_text()
    executables = [n.value for n in ast.walk(_module()) if isinstance(n, ast.keyword) and n.arg == 'executable'
                   and isinstance(n.value, ast.Constant)]
    executables = [e.value for e in executables] + list(_constant('SUBSYSTEMS'))
    assert {'sim_clock', 'driver', 'powertrain', 'vehicle_dynamics', 'battery_pack'} <= set(executables)
    for exe in executables:
        assert f"'{exe} = ev_sim_ros.nodes.{exe}_node:main'" in setup, exe
    text = LAUNCH.read_text()
    assert "'config', 'ros_params.yaml'" in text and 'def generate_launch_description()' in text
    assert (REPO / 'config' / 'ros_params.yaml').is_file()
    assert "glob('launch/*.py')" in setup
