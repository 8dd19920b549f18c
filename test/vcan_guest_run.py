"""Runs inside the UML guest for test_vcan_kernel.py: candump + bms_gateway + battery_pack, for real.

Records ``candump -L vcan0`` while the gateway mirrors the real battery_pack node (driven and
recorded by test/can_pack_driver.py) for DURATION_S seconds at 1x real time, then writes the
gateway's CPU time while the pack ran (from /proc/<pid>/stat) to run.json in OUT_DIR.

Usage: python vcan_guest_run.py OUT_DIR DURATION_S [battery_pack ROS args...]
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def cpu_ticks(pid: int) -> int:
    """Utime + stime of a process, in clock ticks."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return int(fields[11]) + int(fields[12])


def main() -> int:
    """Start candump, the gateway and the pack; stop them in reverse order; keep the logs."""
    out, duration_s = Path(sys.argv[1]), float(sys.argv[2])
    shm = Path('/dev/shm') if os.access('/dev/shm', os.W_OK) else out  # keep the guest's writes in RAM
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    dump = subprocess.Popen(['candump', '-L', 'vcan0'], stdout=open(shm / 'candump.log', 'w'))
    gw_log = open(out / 'gateway.log', 'w')
    gateway = subprocess.Popen([sys.executable, '-m', 'ev_sim_ros.nodes.bms_gateway_node'], env=env,
                               stdout=gw_log, stderr=subprocess.STDOUT)
    pack = subprocess.Popen([sys.executable, '-m', 'ev_sim_ros.nodes.battery_pack_node', *sys.argv[3:]],
                            env=env, stdout=open(out / 'battery_pack.log', 'w'), stderr=subprocess.STDOUT)
    published = out / 'published.jsonl'
    driver = subprocess.Popen([sys.executable, str(HERE / 'can_pack_driver.py'), str(published),
                               str(duration_s)], env=env)
    os.setpriority(os.PRIO_PROCESS, driver.pid, -5)  # it records the oracle: keep it close behind
    deadline = time.monotonic() + 300
    while (not published.exists() or published.stat().st_size == 0) and driver.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    ticks_a, pack_a, wall_a = cpu_ticks(gateway.pid), cpu_ticks(pack.pid), time.monotonic()  # pack is up
    driver.wait(timeout=duration_s + 300)
    ticks_b, pack_b, wall_b = cpu_ticks(gateway.pid), cpu_ticks(pack.pid), time.monotonic()
    for proc in (pack, gateway):
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    time.sleep(0.2)
    dump.send_signal(signal.SIGINT)
    dump.wait(timeout=30)
    if shm != out:
        shutil.copy(shm / 'candump.log', out / 'candump.log')
    hz = os.sysconf('SC_CLK_TCK')
    (out / 'run.json').write_text(json.dumps({
        'gateway_cpu_s': (ticks_b - ticks_a) / hz, 'pack_cpu_s': (pack_b - pack_a) / hz,
        'window_s': wall_b - wall_a,
        'driver_exit': driver.returncode, 'pack_exit': pack.returncode, 'gateway_exit': gateway.returncode}))
    return 0 if driver.returncode == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
