"""Round-trip latency of a ROS 2 robot as an agent sees it (not a test).

Two processes over Fast DDS on loopback (a ROS domain of their own,
localhost-only discovery): the *agent side* publishes a ``geometry_msgs/Twist`` on
``cmd_vel`` at each tick with the agent's command QoS (reliable) and takes
``nav_msgs/Odometry`` on ``odom`` with sensor-data QoS in a callbacks' thread, as
``encircle agent --ros2`` does (:mod:`encircle.runtime.ros2.agent`); the *robot*
answers each command at once with an odometry message that echoes it. The
latency of a tick is the wall time from publishing the command to the agent's
callback holding the odometry that answers it: cmd_vel -> odom -> agent.

    python benchmarks/ros2_latency.py [--ticks 300] [--period 0.05] [--domain 97]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np


def robot() -> None:
    """Echo every command as an odometry message, at once."""
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data

    from encircle.runtime.ros2.agent import COMMAND_QOS

    rclpy.init()
    node = rclpy.create_node("echo_robot")
    pub = node.create_publisher(Odometry, "odom", qos_profile_sensor_data)

    def on_cmd(msg: Twist) -> None:
        odom = Odometry()
        odom.header.stamp = node.get_clock().now().to_msg()
        odom.header.frame_id = "odom"
        odom.twist.twist.linear.x = msg.linear.x
        pub.publish(odom)

    node.create_subscription(Twist, "cmd_vel", on_cmd, COMMAND_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


def agent_side(ticks: int, period: float) -> list[float]:
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from encircle.runtime.ros2.agent import COMMAND_QOS, SPIN_TIMEOUT

    rclpy.init()
    node = rclpy.create_node("agent_side")
    sent: dict[int, float] = {}
    got: dict[int, float] = {}
    lock = threading.Lock()

    def on_odom(msg: Odometry) -> None:
        now = time.perf_counter()
        with lock:
            got.setdefault(round(msg.twist.twist.linear.x * 1e3), now)

    node.create_subscription(Odometry, "odom", on_odom, qos_profile_sensor_data)
    pub = node.create_publisher(Twist, "cmd_vel", COMMAND_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    running = threading.Event()
    running.set()

    def spin() -> None:
        while running.is_set():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    # Until the robot answers (discovery), then the ticks.
    deadline = time.monotonic() + 30
    while not got and time.monotonic() < deadline:
        pub.publish(Twist())
        time.sleep(0.1)
    if not got:
        raise SystemExit("no answer from the robot within 30 s")
    t0 = time.perf_counter()
    for k in range(1, ticks + 1):
        msg = Twist()
        msg.linear.x = k * 1e-3
        sent[k] = time.perf_counter()
        pub.publish(msg)
        time.sleep(max(0.0, t0 + k * period - time.perf_counter()))
    time.sleep(0.5)
    running.clear()
    thread.join()
    with lock:
        return [got[k] - sent[k] for k in sent if k in got]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--period", type=float, default=0.05, help="tick period, s")
    ap.add_argument("--domain", type=int, default=97, help="ROS_DOMAIN_ID of the benchmark")
    ap.add_argument("--robot", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if args.robot:
        robot()
        return
    echo = subprocess.Popen([sys.executable, __file__, "--robot", "--domain", str(args.domain)])
    try:
        lat = np.array(agent_side(args.ticks, args.period))
    finally:
        echo.terminate()
        echo.wait(10)
    row = {
        "ticks": args.ticks,
        "answered": int(lat.size),
        "p50_ms": round(1e3 * float(np.percentile(lat, 50)), 3),
        "p99_ms": round(1e3 * float(np.percentile(lat, 99)), 3),
        "max_ms": round(1e3 * float(lat.max()), 3),
    }
    print(json.dumps(row))


if __name__ == "__main__":
    main()
