"""Benchmark of the CAN frame path: codec encode/decode and the gateway's cost per second of bus.

Prints, for each DBC message, the time to build one frame (counter, clamping, CRC) next to plain
cantools ``Message.encode`` of the same values measured in the same run (the baseline), then the
gateway's CPU time per second of real-time traffic (every DBC message at its cycle, 264 cells,
BatteryState at 10 Hz) on python-can's virtual bus, as a share of one CPU. No timed assertions.

Usage: python benchmarks/bench_gateway.py [--seconds S]
"""

from __future__ import annotations

import argparse
import time

import can


def _per_call_us(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    """Run the measurements and print them."""
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=30.0, help='simulated seconds of bus traffic')
    args = parser.parse_args()

    from sensor_msgs.msg import BatteryState

    from ev_sim_ros.bms_gateway import Gateway
    from ev_sim_ros.can_codec import CanCodec

    codec = CanCodec()
    cells = 264
    sample = {sig.name: (sig.minimum + sig.maximum) / 2 for spec in codec.messages for sig in spec.data_signals}
    sample |= {'ThermalMode': 'cooling', 'CellVoltage': [3.7] * cells, 'CellTemp': [25.0] * cells}
    print(f'codec, per frame ({cells} cells):')
    print(f'  {"message":22s} {"ev_sim_ros":>11s} {"cantools":>9s} {"ratio":>6s} {"decode":>8s}')
    for spec in codec.messages:
        frame = codec.encode(spec.name, sample).message
        plain = spec.message.decode(frame.data, decode_choices=False)
        ours = _per_call_us(lambda s=spec: codec.encode(s.name, sample), 3000)
        base = _per_call_us(lambda s=spec, p=plain: s.message.encode(p, strict=True), 3000)
        dec = _per_call_us(lambda f=frame: codec.decode(f), 3000)
        print(f'  {spec.name:22s} {ours:8.1f} us {base:6.1f} us {ours / base:5.2f}x {dec:5.1f} us')

    state = BatteryState()
    state.voltage, state.current, state.percentage = 330.0, -40.0, 0.7
    state.charge, state.capacity, state.design_capacity, state.temperature = 70.0, 108.0, 111.0, 28.0
    state.cell_voltage = [3.75] * cells
    state.cell_temperature = [28.0] * cells
    gw = Gateway(codec, lambda: can.Bus(interface='virtual', channel='bench', receive_own_messages=False),
                 period_s=0.1)
    steps = int(args.seconds * 100)  # a 10 ms clock, the fastest DBC cycle
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for k in range(steps):
        now = k * 0.01
        if k % 10 == 0:
            gw.on_battery_state(state, now)
        gw.tick(now, catch_up=True)
    cpu = time.process_time() - cpu0
    wall = time.perf_counter() - wall0
    gw.close()
    s = gw.stats
    print(f'gateway: {s.sent} frames for {args.seconds:g} s of bus ({s.sent / args.seconds:.0f} frames/s), '
          f'{cpu:.2f} s CPU ({wall:.2f} s wall)')
    print(f'  CPU share at 1x real time: {cpu / args.seconds:.1%} of one CPU '
          f'({cpu / s.sent * 1e6:.0f} us per frame incl. the BatteryState mapping)')


if __name__ == '__main__':
    main()
