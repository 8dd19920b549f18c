"""Stand-in for the battery pack in the CAN kernel test: publishes every gateway input at 10 Hz.

Topics and types come from the contract; the values change every step (so a decoded frame can only
match the step it came from) and each published BatteryState is logged, as float32 like the wire,
to a JSON-lines file with its wall-clock publication time (cell arrays as float32 bytes in hex).

Usage: python can_pack_publisher.py LOG.jsonl DURATION_S [--cells N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    """Publish for DURATION_S seconds after the gateway has subscribed."""
    parser = argparse.ArgumentParser()
    parser.add_argument('log')
    parser.add_argument('duration_s', type=float)
    parser.add_argument('--cells', type=int, default=264)
    args = parser.parse_args(argv)

    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from ev_sim_ros.contracts import message_class, topic_contract

    contract = topic_contract()
    keys = ('battery/state', 'battery/limits', 'battery/status', 'ambient/temperature', 'vehicle/odom')
    rclpy.init()
    node = rclpy.create_node('can_pack_publisher')
    pubs = {k: node.create_publisher(message_class(contract.topic(k).type), contract.topic(k).name,
                                      contract.qos_depth) for k in keys}
    deadline = time.monotonic() + 180.0
    while pubs['battery/state'].get_subscription_count() < 1 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if time.monotonic() >= deadline:
        print('can_pack_publisher: the gateway never subscribed', file=sys.stderr)
        return 3
    def f32(x: float) -> float:  # float32-exact, but a Python float (rclpy serialises np.float32 as 0)
        return float(np.float32(x))

    out = open(args.log, 'w', encoding='utf-8')
    step = [0]

    def publish() -> None:
        k = step[0]
        step[0] += 1
        bat = message_class(contract.topic('battery/state').type)()
        bat.header.stamp = node.get_clock().now().to_msg()
        bat.voltage, bat.current = f32(330.0 - 0.037 * k), f32(-80.0 + 1.3 * (k % 50))
        bat.percentage, bat.charge = f32(0.8 - 0.0003 * k), f32(86.4 - 0.033 * k)
        bat.capacity, bat.design_capacity, bat.temperature = f32(108.0), f32(111.0), f32(27.0 + 0.01 * k)
        bat.power_supply_status, bat.power_supply_health = 2, 1
        cells = np.arange(args.cells)
        bat.cell_voltage = (3.60 + 0.001 * ((cells + 7 * k) % 150)).astype(np.float32).tolist()
        bat.cell_temperature = (25.0 + 0.1 * ((cells + k) % 70)).astype(np.float32).tolist()
        limits = message_class(contract.topic('battery/limits').type)()
        limits.name = ['charge_current_limit_a', 'discharge_current_limit_a', 'charge_power_limit_w',
                       'discharge_power_limit_w']
        limits.effort = [100.0 + k % 7, 300.0 - k % 11, 40_000.0, 100_000.0 - 100.0 * (k % 9)]
        status = message_class(contract.topic('battery/status').type)()
        status.status = [DiagnosticStatus(name='battery_pack', values=[
            KeyValue(key=key, value=value) for key, value in {
                'soh': '0.973', 'temp_min_c': '25.0', 'temp_max_c': '31.9',
                'temp_mean_c': f'{27.0 + 0.01 * k:.2f}',
                'thermal_mode': ('off', 'heating', 'cooling')[k // 20 % 3], 'over_voltage': '0',
                'under_voltage': '0', 'over_temperature': '0', 'over_current': str(k // 30 % 2),
                'low_soc': '0'}.items()])]
        ambient = message_class(contract.topic('ambient/temperature').type)(temperature=12.5 + 0.01 * k)
        odom = message_class(contract.topic('vehicle/odom').type)()
        odom.twist.twist.linear.x = 10.0 + 0.05 * (k % 100)
        t_pub = time.time()  # before the gateway can possibly have it
        for key, msg in zip(keys, (bat, limits, status, ambient, odom), strict=True):
            pubs[key].publish(msg)
        out.write(json.dumps({
            't': t_pub, 'k': k, 'voltage': float(bat.voltage), 'current': float(bat.current),
            'percentage': float(bat.percentage), 'charge': float(bat.charge),
            'cell_voltage': np.asarray(bat.cell_voltage, np.float32).tobytes().hex(),  # cheap to write in the guest
            'cell_temperature': np.asarray(bat.cell_temperature, np.float32).tobytes().hex()}) + '\n')

    node.create_timer(contract.period_s, publish)
    end = time.monotonic() + args.duration_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    out.close()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
