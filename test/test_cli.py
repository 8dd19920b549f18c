"""ev-sim simulate and compare, end to end on short drives."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from ev_sim_ros.commands.compare import compare, metrics


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, '-m', 'ev_sim_ros.cli', *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope='module')
def short_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('sim')
    cycle = tmp / 'short.csv'
    cycle.write_text('time_s,speed_kmh\n0,0\n10,50\n40,50\n55,0\n60,0\n', encoding='utf-8')
    out = tmp / 'out'
    proc = run_cli('simulate', '--cycle', str(cycle), '--soh', '0.95', '--ambient-c', '20', '--soc0', '0.8',
                   '--aux-current-a', '5.5', '--seed', '1', '--out', str(out), '--csv', cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    return out, proc.stdout


def test_simulate_writes_every_output(short_run):
    out, stdout = short_run
    for name in ('signals.parquet', 'signals.csv', 'cells.parquet', 'signals.png', 'summary.json'):
        assert (out / name).is_file(), name
    df = pd.read_parquet(out / 'signals.parquet')
    assert len(df) == 601 and np.allclose(np.diff(df['time_s']), 0.1)
    for col in ('speed_mps', 'accelerator_pedal', 'brake_pedal', 'motor_speed_radps', 'motor_torque_nm',
                'dc_power_w', 'pack_current_a', 'pack_voltage_v', 'soc', 'temp_mean_c', 'temp_max_c'):
        assert col in df.columns
    cells = pd.read_parquet(out / 'cells.parquet')
    assert len([c for c in cells.columns if c.startswith('cell_voltage_v.')]) == 264
    meta = json.loads((out / 'summary.json').read_text())
    assert meta['scenario']['soh'] == '0.95' and meta['scenario']['vehicle'] == 'vw_egolf'
    assert 'kWh/100 km' in stdout and 'SOC 80.00 %' in stdout
    assert meta['summary']['distance_km'] == pytest.approx(0.5 * 10 * 50 / 3.6 / 1000 + 30 * 50 / 3.6 / 1000
                                                           + 0.5 * 15 * 50 / 3.6 / 1000, rel=0.01)


def test_compare_identical_logs_is_perfect(short_run):
    out, _ = short_run
    rows = {r[0]: r for r in compare(out / 'signals.parquet', out / 'signals.csv')}
    for name in ('speed', 'current', 'voltage', 'soc', 'internal_temp'):
        assert rows[name][2] < 1e-6
        assert rows[name][3] == pytest.approx(1.0)


def test_compare_accepts_table_i_sampling(short_run, tmp_path):
    """A reference logged at seed 1's Table I periods: each signal on its own time base."""
    out, _ = short_run
    df = pd.read_parquet(out / 'signals.parquet')
    periods = {'speed_mps': 19.0, 'pack_current_a': 0.1, 'pack_voltage_v': 0.1, 'soc': 11.0, 'temp_mean_c': 41.0}
    rows = []
    for col, period in periods.items():
        keep = np.isclose(np.mod(df['time_s'] + 1e-9, period), 0.0, atol=1e-6)
        for t, v in zip(df['time_s'][keep], df[col][keep], strict=True):
            rows.append({'time_s': t, col: v})
    ref = pd.DataFrame(rows).sort_values('time_s')
    ref['pack_voltage_v'] = ref['pack_voltage_v'] + 2.0  # a 2 V offset -> RMSE 2 V
    ref.to_csv(tmp_path / 'real.csv', index=False)
    proc = run_cli('compare', str(out / 'signals.parquet'), str(tmp_path / 'real.csv'), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert 'Battery signal' in proc.stdout and 'RMSE' in proc.stdout
    result = {r[0]: r for r in compare(out / 'signals.parquet', tmp_path / 'real.csv')}
    assert result['voltage'][2] == pytest.approx(2.0, rel=1e-3)
    assert result['current'][2] < 1e-9


def test_r2_is_one_minus_ss_res_over_ss_tot():
    t = np.arange(0, 10.01, 0.1)
    real = (t, np.sin(t))
    sim = (t, np.sin(t) + 0.1)
    rmse, r2, n = metrics(sim, real)
    y = np.sin(t)
    assert rmse == pytest.approx(0.1)
    assert r2 == pytest.approx(1 - np.sum(0.1 ** 2 * np.ones_like(t)) / np.sum((y - y.mean()) ** 2))
    assert n == len(t)
