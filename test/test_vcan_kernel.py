"""The real SocketCAN path: bms_gateway on vcan0 inside a User Mode Linux kernel, checked from candump.

Boots the sandbox (ev_sim_ros.vcan_sandbox), runs test/vcan_guest_run.py inside (candump -L vcan0,
the gateway node, a 264-cell pack publisher, 20 s at 1x real time) and checks the recorded bus:
every DBC message present, periods against GenMsgCycleTime, decoded values against the published
BatteryState within the DBC resolution, counters without gaps, CRCs, every cell in the pages.
The figures (period error p50/p99 per message, frames/s, gateway CPU share) are printed.
"""

import json
import os
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from ev_sim_ros import vcan_sandbox
from ev_sim_ros.can_codec import CanCodec

HERE = Path(__file__).resolve().parent
DURATION_S = 20.0
CELLS = 264
PERIOD_TOL_S = 0.005


@pytest.fixture(scope='module')
def kernel_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('vcan')
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(100 + os.getpid() % 30))
    with open(out / 'guest.out', 'w') as log:
        status = vcan_sandbox.run([sys.executable, str(HERE / 'vcan_guest_run.py'), str(out), str(DURATION_S)],
                                  env=env, cwd=HERE.parent, timeout_s=900, stdout=log, stderr=log)
    guest = (out / 'guest.out').read_text()
    assert status == 0, f'guest run failed ({status}):\n{guest[-3000:]}'
    codec = CanCodec()
    frames = list(can.LogReader(str(out / 'candump.log')))
    published = [json.loads(line) for line in (out / 'published.jsonl').read_text().splitlines()]
    for p in published:
        for key in ('cell_voltage', 'cell_temperature'):
            p[key] = np.frombuffer(bytes.fromhex(p[key]), np.float32).astype(float)
    run = json.loads((out / 'run.json').read_text())
    return codec, frames, published, run, out


def by_message(codec, frames):
    groups = {}
    for frame in frames:
        groups.setdefault(codec.by_id[frame.arbitration_id].name, []).append(frame)
    return groups


@pytest.mark.slow
def test_every_dbc_message_is_on_the_bus(kernel_run):
    codec, frames, _published, _run, _out = kernel_run
    assert set(by_message(codec, frames)) == set(codec.specs)


@pytest.mark.slow
def test_periods_match_the_dbc_cycle_times(kernel_run):
    codec, frames, _published, run, _out = kernel_run
    report, errors = [], []
    for name, group in by_message(codec, frames).items():
        cycle = codec.specs[name].cycle_s
        t = np.array([f.timestamp for f in group])
        err = np.abs(np.diff(t) - cycle)
        within = float(np.mean(err <= PERIOD_TOL_S))
        mean_period = (t[-1] - t[0]) / (len(t) - 1)
        p50 = np.percentile(err, 50)
        report.append(f'{name:22s} cycle {cycle * 1e3:6.0f} ms  n={len(t):5d}  |err| p50 {p50 * 1e3:6.2f} ms'
                      f'  p99 {np.percentile(err, 99) * 1e3:7.2f} ms  within ±5 ms {within:6.1%}'
                      f'  mean period {mean_period * 1e3:8.3f} ms')
        assert p50 <= PERIOD_TOL_S, report[-1]
        assert abs(mean_period - cycle) <= PERIOD_TOL_S, report[-1]  # absolute deadlines: no drift
        errors.append(err)
    within = float(np.mean(np.concatenate(errors) <= PERIOD_TOL_S))
    report.append(f'all periods within ±5 ms: {within:.1%}')
    span = frames[-1].timestamp - frames[0].timestamp
    report.append(f'bus: {len(frames) / span:.1f} frames/s over {span:.1f} s; gateway CPU '
                  f'{run["gateway_cpu_s"] / run["window_s"]:.1%} of one guest CPU')
    print('\n' + '\n'.join(report))
    # The periods off by more than 5 ms come from stalls of the host VM, which a plain sleep loop on the
    # host shows too (docs/can.md); the gateway's own contribution is the p50.
    assert within >= 0.75, '\n'.join(report)


@pytest.mark.slow
def test_counters_and_checksums(kernel_run):
    codec, frames, _published, _run, _out = kernel_run
    for name, group in by_message(codec, frames).items():
        decoded = [codec.decode(f) for f in group]
        assert all(d.crc_ok for d in decoded), name
        counters = np.array([d.counter for d in decoded])
        assert np.all(np.diff(counters) % 16 == 1), f'{name}: counter gap'


@pytest.mark.slow
def test_every_cell_is_in_the_pages(kernel_run):
    codec, frames, _published, _run, _out = kernel_run
    for name in ('BMS_CellVoltages', 'BMS_CellTemperatures'):
        seen = set()
        for frame in by_message(codec, frames)[name]:
            seen |= {i for i, v in codec.decode(frame).cells.items() if v is not None}
        assert seen == set(range(CELLS)), name


def candidates(published, t, n=3):
    """The last ``n`` published samples before ``t`` (DDS delivery takes a moment)."""
    times = np.array([p['t'] for p in published])
    i = int(np.searchsorted(times, t, side='right'))
    return published[max(0, i - n):i]


@pytest.mark.slow
def test_decoded_values_equal_the_published_ones(kernel_run):
    codec, frames, published, _run, _out = kernel_run
    checks = {'PackVoltage': ('voltage', 1.0), 'PackCurrent': ('current', 1.0), 'SOC': ('percentage', 100.0),
              'RemainingCapacity': ('charge', 1.0)}
    groups = by_message(codec, frames)
    matched = 0
    in_window = lambda f: published[0]['t'] + 0.5 < f.timestamp < published[-1]['t']  # noqa: E731
    for name in ('BMS_PackVI', 'BMS_SOC'):
        for frame in filter(in_window, groups[name]):
            d = codec.decode(frame)
            for sig, (field, scale) in checks.items():
                if sig in d.signals:
                    step = codec.resolution(sig)
                    options = [p[field] * scale for p in candidates(published, frame.timestamp)]
                    assert min(abs(d.signals[sig] - v) for v in options) <= step / 2 + 1e-6, (sig, d.signals[sig])
                    matched += 1
    for name, field in (('BMS_CellVoltages', 'cell_voltage'), ('BMS_CellTemperatures', 'cell_temperature')):
        for frame in filter(in_window, groups[name]):
            d = codec.decode(frame)
            step = codec.resolution(codec.specs[name].pages[0][0])
            options = candidates(published, frame.timestamp)
            assert any(all(abs(v - p[field][i]) <= step / 2 + 1e-6 for i, v in d.cells.items() if v is not None)
                       for p in options), (name, d.cells)
            matched += 1
    assert matched > 1000


def test_machine_sources_are_read_from_both_apt_formats(tmp_path):
    (tmp_path / 'sources.list.d').mkdir()
    (tmp_path / 'sources.list').write_text('deb [signed-by=/k.gpg] http://mirror.example/debian bookworm main\n'
                                           '# deb http://old.example/debian buster main\n')
    (tmp_path / 'sources.list.d' / 'debian.sources').write_text(
        'Types: deb\nURIs: http://m2.example/debian\nSuites: bookworm bookworm-updates\nComponents: main\n'
        'Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg\n\n'
        'Types: deb\nURIs: http://m2.example/debian-security\nSuites: bookworm-security\nComponents: main\n\n'
        'Types: deb\nURIs: http://third.example/node\nSuites: nodistro\nComponents: main\nEnabled: no\n')
    sources = vcan_sandbox.machine_sources(tmp_path)
    assert [(s.uri, s.suite) for s in sources] == [
        ('http://mirror.example/debian', 'bookworm'), ('http://m2.example/debian', 'bookworm'),
        ('http://m2.example/debian', 'bookworm-updates'), ('http://m2.example/debian-security', 'bookworm-security')]
    mirror, own = vcan_sandbox.debian_sources(sources, 'bookworm')
    assert mirror.line('forky') == 'deb [signed-by=/k.gpg] http://mirror.example/debian forky main'
    assert len(own) == 4
    with pytest.raises(vcan_sandbox.SandboxError, match='EV_SIM_UML_MIRROR'):
        vcan_sandbox.debian_sources(sources, 'noble')


def test_guest_script_passes_env_and_cwd_and_reports_status(tmp_path):
    kit = vcan_sandbox.UmlKit(tmp_path, tmp_path / 'linux.uml', tmp_path / 'modroot', tmp_path / 'bin', '7.2.7')
    script = vcan_sandbox._guest_script(kit, ['python', '-c', 'print("a b")'], Path('/work/x y'),
                                        {'ROS_DOMAIN_ID': '101', 'WEIRD': "it's", 'bad-name': '1'}, tmp_path)
    assert "export ROS_DOMAIN_ID=101" in script and "export WEIRD='it'\"'\"'s'" in script
    assert 'bad-name' not in script
    assert "cd '/work/x y' && python -c 'print(\"a b\")'" in script
    assert f'> {tmp_path}/status' in script and 'ip link add dev vcan0 type vcan' in script
