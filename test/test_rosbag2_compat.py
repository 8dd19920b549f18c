"""The recorder's files read by rosbag2's own reading path: libmcap 1.3.0 as Jazzy's plugin uses it.

test/rosbag2_mcap_check.cpp repeats what rosbag2_storage_mcap (Jazzy) does before ``ros2 bag play``
and ``ros2 bag info`` (summary with fallback scan, rosbag2 record, Statistics, a schema per channel,
one serialization format, message indexes, log-time-ordered reading). Needs g++, libzstd-dev and
liblz4-dev (apt); libmcap's headers are in test/third_party.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from ev_sim_ros.engine import Scenario
from ev_sim_ros.engine_log import write_engine_log
from ev_sim_ros.mcap_writer import recover
from ev_sim_ros.model.cycle import load_cycle
from ev_sim_ros.model.params import load_vehicle

HERE = Path(__file__).resolve().parent
HAVE_TOOLS = (shutil.which('g++') is not None and Path('/usr/include/zstd.h').exists()
              and Path('/usr/include/lz4.h').exists())
pytestmark = pytest.mark.skipif(not HAVE_TOOLS, reason='needs g++, libzstd-dev and liblz4-dev (apt)')


@pytest.fixture(scope='module')
def checker(tmp_path_factory) -> Path:
    """The compiled rosbag2-style reader."""
    exe = tmp_path_factory.mktemp('bin') / 'rosbag2_mcap_check'
    subprocess.run(['g++', '-std=c++17', '-O1', '-I', str(HERE / 'third_party' / 'libmcap-1.3.0' / 'include'),
                    str(HERE / 'rosbag2_mcap_check.cpp'), '-o', str(exe), '-lzstd', '-llz4'],
                   check=True, timeout=600)
    return exe


def _check(exe: Path, path: Path) -> tuple[int, dict[str, str]]:
    run = subprocess.run([str(exe), str(path)], capture_output=True, text=True, timeout=120)
    lines = run.stdout.splitlines()
    fields = {line.split(' ', 1)[0]: line.split(' ', 1)[1] for line in lines if ' ' in line}
    fields['last'] = lines[-1] if lines else ''
    return run.returncode, fields


def test_rosbag2_reads_a_recorded_drive(checker, tmp_path):
    path = tmp_path / 'drive.mcap'
    scenario = Scenario(vehicle=load_vehicle('vw_egolf'), cycle=load_cycle('udds').head(60.0))
    stats = write_engine_log(scenario, path, plan='paper+full')
    code, out = _check(checker, path)
    assert code == 0 and out['last'] == 'OK', out
    assert out['profile'] == 'ros2'
    assert int(out['statistics_messages']) == int(out['read_messages']) == stats.messages
    assert int(out['duration_ns']) == 60 * 10**9
    assert int(out['rosbag2_metadata_bytes']) > 1000


def test_a_killed_file_needs_recover_before_ros2_bag_play(checker, tmp_path):
    path = tmp_path / 'drive.mcap'
    scenario = Scenario(vehicle=load_vehicle('vw_egolf'), cycle=load_cycle('udds').head(30.0))
    write_engine_log(scenario, path, plan='full')
    killed = tmp_path / 'killed.mcap'
    killed.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    code, out = _check(checker, killed)
    assert code == 1 and out['last'] == 'FAIL no message indexes'  # rosbag2: no time-ordered playback
    fixed = tmp_path / 'fixed' / 'drive.mcap'
    fixed.parent.mkdir()
    stats = recover(killed, fixed)
    code, out = _check(checker, fixed)
    assert code == 0 and int(out['read_messages']) == stats.messages > 0, out
