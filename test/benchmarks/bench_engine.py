"""Benchmark: simulated seconds per wall second of the in-process engine (prints figures, no assertion).

The 264-cell e-Golf on UDDS and HWFET, one core (the process is pinned to one CPU where the OS
allows), with and without per-cell recording, and the lumped one-cell pack of the same vehicle as
the baseline measured in the same run. Target: >= 2,000x real time for the full pack.

Run: python test/benchmarks/bench_engine.py [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import time

from ev_sim_ros.engine import Engine, Scenario
from ev_sim_ros.model import load_cycle, load_vehicle


def best_of(scenario: Scenario, repeat: int, record_cells: bool) -> float:
    """Best process-time of ``repeat`` runs (the least disturbed by other load)."""
    best = float('inf')
    for _ in range(repeat):
        t0 = time.process_time()
        Engine(scenario, record_cells=record_cells).run()
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    """Print real-time factors per cycle and pack model."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    vehicle = load_vehicle('vw_egolf')
    print(f'{"cycle":8s}{"pack":22s}{"wall s":>9s}{"x real time":>13s}{"vs lumped":>11s}')
    for name in ('udds', 'hwfet'):
        cycle = load_cycle(name)
        lumped = best_of(Scenario(vehicle, cycle, lumped=True), args.repeat, False)
        for label, lump, cells in (('lumped (1 cell)', True, False), ('264 cells', False, False),
                                   ('264 cells + recording', False, True)):
            wall = lumped if lump and not cells else best_of(Scenario(vehicle, cycle, lumped=lump), args.repeat, cells)
            print(f'{name:8s}{label:22s}{wall:9.3f}{cycle.duration_s / wall:13.0f}{wall / lumped:10.2f}x')


if __name__ == '__main__':
    main()
