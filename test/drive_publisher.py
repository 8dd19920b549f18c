"""A small stand-in for the suite in recorder tests: publishes a synthetic drive on the real topics.

Step k is stamped k * 0.1 s on /clock, battery/state (with per-cell arrays), vehicle/odom,
ambient/temperature and the other contract topics; every value is a known function of k
(:func:`value`), so a test can check what the recorder wrote. Waits until ``--subscribers``
subscriptions are matched on every topic before the first step.

Usage: python drive_publisher.py STEPS [--rate HZ] [--subscribers N] [--hold-s S] [--progress]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

NS = 1_000_000_000
PERIOD_NS = 100_000_000
CELLS = 12


def value(signal: str, k: int) -> float:
    """The value the drive publishes for ``signal`` at step k (float32-exact where it is float32)."""
    import numpy as np

    f32 = {'current': -50.0 + (k % 97) * 1.25, 'voltage': 350.0 - (k % 53) * 0.5,
           'percentage': 0.9 - k * 1e-5, 'temperature': 25.0 + (k // 10) * 0.01}
    if signal in f32:
        return float(np.float32(f32[signal]))
    if signal == 'speed':
        return 10.0 + 5.0 * math.sin(k / 50.0)
    if signal == 'ambient':
        return 20.0 + (k // 600) * 0.5
    raise KeyError(signal)


def main(argv: list[str] | None = None) -> int:
    """Publish STEPS steps, then keep the node alive for --hold-s seconds (lets DDS deliver)."""
    parser = argparse.ArgumentParser()
    parser.add_argument('steps', type=int)
    parser.add_argument('--rate', type=float, default=0.0, help='steps per wall second, 0 = max')
    parser.add_argument('--subscribers', type=int, default=1)
    parser.add_argument('--hold-s', type=float, default=2.0)
    parser.add_argument('--start-step', type=int, default=0)
    parser.add_argument('--progress', action='store_true', help='print each step once published')
    args = parser.parse_args(argv)

    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from ev_sim_ros.contracts import message_class, topic_contract

    contract = topic_contract()
    rclpy.init()
    node = rclpy.create_node('drive_publisher')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {key: node.create_publisher(message_class(spec.type), spec.name, qos)
            for key, spec in contract.topics.items()}
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() < args.subscribers for k, p in pubs.items()) \
            and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if time.monotonic() >= deadline:
        print('drive_publisher: subscribers never matched', file=sys.stderr)
        return 3
    time.sleep(0.5)
    t0 = time.monotonic()
    for k in range(args.start_step, args.start_step + args.steps):
        stamp_ns = k * PERIOD_NS
        msgs = {key: message_class(spec.type)() for key, spec in contract.topics.items()}
        for key, msg in msgs.items():
            stamp = msg.clock if key == '/clock' else getattr(msg, 'header', None)
            stamp = getattr(stamp, 'stamp', stamp)
            if stamp is not None:
                stamp.sec, stamp.nanosec = divmod(stamp_ns, NS)
            if hasattr(msg, 'header'):
                msg.header.frame_id = contract.frame_id
        bat = msgs['battery/state']
        for field in ('current', 'voltage', 'percentage', 'temperature'):
            setattr(bat, field, value(field, k))
        bat.cell_voltage = [value('voltage', k) / CELLS] * CELLS
        bat.cell_temperature = [value('temperature', k)] * CELLS
        bat.present = True
        msgs['vehicle/odom'].twist.twist.linear.x = value('speed', k)
        msgs['vehicle/odom'].pose.pose.position.x = 0.1 * k
        msgs['ambient/temperature'].temperature = value('ambient', k)
        msgs['powertrain/power'].name = ['dc_power_w', 'motor_inverter_loss_w', 'gear_loss_w']
        msgs['powertrain/power'].effort = [value('current', k) * value('voltage', k), 1.0, 2.0]
        status = msgs['driver/status']
        status.level = DiagnosticStatus.OK
        status.name, status.message = 'driver', 'driving'
        status.values = [KeyValue(key='step', value=str(k))]
        for key, msg in msgs.items():
            pubs[key].publish(msg)
        if args.progress:
            print(k, flush=True)
        if args.rate > 0:
            time.sleep(max(0.0, t0 + (k - args.start_step + 1) / args.rate - time.monotonic()))
    for pub in pubs.values():  # reliable: stay until every subscriber has every message (retransmissions)
        pub.wait_for_all_acked(Duration(seconds=60))
    end = time.monotonic() + args.hold_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
