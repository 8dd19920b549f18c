"""Build the package with real colcon and start its executables the way ``ros2 run`` finds them.

``colcon list`` must see an ament_python package; after ``source install/setup.bash`` every
console script must be at ``get_package_prefix('ev_sim_ros')/lib/ev_sim_ros/<exe>`` (the ament
index lookup of ``ros2 run``), the installed share directory must hold the launch file, the
params file and the contracts, and each node executable must start from there and stop on SIGINT.
"""

from __future__ import annotations

import ast
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from node_suite import domain_id, ros_env

REPO = Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log', '__pycache__', '*.egg-info',
                                '.ruff_cache', '.pytest_cache', 'ev_sim_logs', 'out')
# executable -> line it prints once up (sim time, so the subsystem nodes wait quietly for /clock)
STARTS = {'driver': 'waiting for /clock', 'powertrain': 'waiting for /clock',
          'vehicle_dynamics': 'waiting for /clock', 'battery_pack': 'waiting for /clock',
          'sim_clock': 'waiting for nodes'}
LOOKUP = ("import os, sys\n"
          "from ament_index_python.packages import get_package_prefix\n"
          "exe = os.path.join(get_package_prefix('ev_sim_ros'), 'lib', 'ev_sim_ros', sys.argv[1])\n"
          "os.execv(exe, [exe, *sys.argv[2:]])\n")


def _console_scripts() -> list[str]:
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict) and any(getattr(k, 'value', None) == 'console_scripts' for k in node.keys):
            value = node.values[[getattr(k, 'value', None) for k in node.keys].index('console_scripts')]
            return [ast.literal_eval(e).split('=')[0].strip() for e in value.elts]
    raise AssertionError('setup.py declares no console_scripts')


def _sourced(install: Path, command: str) -> list[str]:
    return ['bash', '-c', f'source {install}/setup.bash && {command}']


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    base = tmp_path_factory.mktemp('colcon')
    src = base / 'src' / 'ev_sim_ros'
    shutil.copytree(REPO, src, ignore=IGNORE)
    colcon = [sys.executable, '-m', 'colcon']
    listed = subprocess.run([*colcon, 'list', '--base-paths', str(src)], capture_output=True, text=True,
                            cwd=base, timeout=300)
    build = subprocess.run([*colcon, '--log-base', str(base / 'log'), 'build', '--base-paths', str(src),
                            '--build-base', str(base / 'build'), '--install-base', str(base / 'install')],
                           capture_output=True, text=True, cwd=base, timeout=900)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return base / 'install', listed.stdout


@pytest.mark.ros
def test_colcon_sees_an_ament_python_package(colcon_install):
    _install, listed = colcon_install
    assert '(ros.ament_python)' in listed and listed.startswith('ev_sim_ros'), listed


@pytest.mark.ros
def test_every_executable_is_found_through_the_ament_index(colcon_install):
    install, _ = colcon_install
    probe = ("import json, os, ev_sim_ros\n"
             "from ament_index_python.packages import get_package_prefix, get_package_share_directory\n"
             "from ev_sim_ros.resources import share_dir\n"
             "prefix = get_package_prefix('ev_sim_ros')\n"
             "d = os.path.join(prefix, 'lib', 'ev_sim_ros')\n"
             "print(json.dumps({'prefix': prefix, 'share': get_package_share_directory('ev_sim_ros'),\n"
             "                  'module': ev_sim_ros.__file__, 'resources': str(share_dir()),\n"
             "                  'exes': {f: os.access(os.path.join(d, f), os.X_OK) for f in os.listdir(d)}}))\n")
    out = subprocess.run(_sourced(install, f'{sys.executable} -c "$0"') + [probe], capture_output=True, text=True,
                         env=ros_env(domain_id(30)), timeout=120, cwd=install)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(info['prefix']) == install / 'ev_sim_ros'
    assert info['module'].startswith(str(install)), 'imports the source checkout, not the install'
    assert info['resources'] == info['share']
    for exe in _console_scripts():
        assert info['exes'].get(exe) is True, f'{exe} missing or not executable in lib/ev_sim_ros'
    share = Path(info['share'])
    for path in ('launch/ev_sim.launch.py', 'config/ros_params.yaml', 'msg_defs/topics.yaml', 'package.xml',
                 'config/vehicles/vw_egolf.yaml', 'config/cycles/udds.csv'):
        assert (share / path).is_file(), path


@pytest.mark.ros
@pytest.mark.parametrize('exe', sorted(STARTS))
def test_node_executable_starts_from_the_install_and_stops_on_sigint(colcon_install, tmp_path, exe):
    install, _ = colcon_install
    params = [] if exe == 'sim_clock' else ['--ros-args', '-p', 'use_sim_time:=true']
    log = tmp_path / f'{exe}.log'
    with open(log, 'w') as f:
        proc = subprocess.Popen(_sourced(install, f'exec {sys.executable} -c "$0" "$@"') + [LOOKUP, exe, *params],
                                env=ros_env(domain_id(31 + sorted(STARTS).index(exe))), stdout=f,
                                stderr=subprocess.STDOUT, cwd=tmp_path)
        try:
            deadline = time.monotonic() + 120.0
            while time.monotonic() < deadline and STARTS[exe] not in log.read_text() and proc.poll() is None:
                time.sleep(0.2)
            assert STARTS[exe] in log.read_text(), log.read_text()
            proc.send_signal(signal.SIGINT)
            assert proc.wait(30) == 0, log.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
