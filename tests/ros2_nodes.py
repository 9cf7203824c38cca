"""Plain rclpy nodes for the ROS 2 tests: robots, a target, and hostile publishers.

Nothing here imports encircle: the robots are not encircle's world but an
emulator of our own (a unicycle that integrates ``cmd_vel`` through a
first-order lag with noise and publishes ``odom`` in a frame whose origin is its
start pose, and stops when its commands stop, as base drivers do).

Run as ``python tests/ros2_nodes.py KIND JSON``:

``robots``
    ``{"poses": [[x, y, theta], ...], "out": path, "tau": s, "noise": m/s,
    "odom_noise": m, "rate": Hz, "duration": s, "odom_stop_file": path, "odom_topics": {i: topic}}``:
    robot i under ``/r<i>`` (no odometry once ``odom_stop_file`` exists); at the
    end (SIGTERM or ``duration``) writes ``out`` (npz): the true poses, the target as
    heard on ``/target/pose``, and every command received, each with its wall time.
``target``
    ``{"start": [x, y], "heading": rad, "speed": m/s, "rate": Hz, "duration": s,
    "type": "pose" | "point", "frame": id}``: the target on ``/target/pose``.
``publish``
    ``{"publishers": [{"topic": ..., "type": "odom" | "pose" | "twist", "frame": id,
    "values": [...], "stamp_offset": s}, ...], "rate": Hz, "duration": s}``: each
    publisher's one message, repeated (hostile or broken publishers, in one process).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from visualization_msgs.msg import MarkerArray

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
STOP = []


def _on_term(signum, frame):
    STOP.append(signum)


def _stamp(msg, t):
    msg.header.stamp.sec = math.floor(t)
    msg.header.stamp.nanosec = int((t - math.floor(t)) * 1e9)


def robots(cfg: dict) -> None:
    rng = np.random.default_rng(cfg.get("seed", 1))
    node = rclpy.create_node("robot_emulator")
    poses = np.array(cfg["poses"], dtype=float)
    n = len(poses)
    start = poses.copy()
    cmd = np.zeros((n, 2))
    act = np.zeros((n, 2))
    last_cmd = np.full(n, -math.inf)
    tau, noise, odom_noise = (
        cfg.get("tau", 0.05),
        cfg.get("noise", 0.002),
        cfg.get("odom_noise", 0.001),
    )
    rec_t, rec_p, tgt, cmds = [], [], [], []
    pubs = []
    for i in range(n):
        topic = cfg.get("odom_topics", {}).get(str(i + 1), f"/r{i + 1}/odom")
        pubs.append(node.create_publisher(Odometry, topic, qos_profile_sensor_data))

        def on_cmd(msg, i=i):
            cmd[i] = (msg.linear.x, msg.angular.z)
            last_cmd[i] = time.time()
            cmds.append((time.time(), i + 1, msg.linear.x, msg.angular.z))

        node.create_subscription(Twist, f"/r{i + 1}/cmd_vel", on_cmd, RELIABLE)

    def on_target(msg):
        q = msg.pose.orientation
        tgt.append(
            (time.time(), msg.pose.position.x, msg.pose.position.y, 2 * math.atan2(q.z, q.w))
        )

    node.create_subscription(PoseStamped, "/target/pose", on_target, qos_profile_sensor_data)
    # What the agents show (diagnostics and markers), as a viewer would see it.
    views: dict = {"diagnostics": {}, "markers": {}, "marked_at": {}}

    def on_diag(msg):
        for st in msg.status:
            views["diagnostics"][st.name] = {
                "level": int.from_bytes(st.level, "little")
                if isinstance(st.level, bytes)
                else int(st.level),
                "message": st.message,
                "values": {kv.key: kv.value for kv in st.values},
            }

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    for i in range(n):

        def on_markers(msg, i=i):
            views["marked_at"][str(i + 1)] = time.time()
            views["markers"][str(i + 1)] = [
                {"ns": m.ns, "id": m.id, "type": m.type, "frame": m.header.frame_id,
                 "x": m.pose.position.x, "y": m.pose.position.y,
                 "points": [[p.x, p.y] for p in m.points]}
                for m in msg.markers
            ]  # fmt: skip

        node.create_subscription(MarkerArray, f"/r{i + 1}/markers", on_markers, 10)
    dt = 1.0 / cfg.get("rate", 100.0)
    t0 = time.time()
    t_prev = t0
    k = 0
    # The callbacks in a thread of their own, so that commands never queue behind the
    # integration (nor the integration behind the agents' diagnostics and markers).
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    running = threading.Event()
    running.set()

    def spin():
        while running.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    while not STOP and time.time() - t0 < cfg.get("duration", 60.0):
        now = time.time()
        h = now - t_prev
        t_prev = now
        # The base's watchdog: no command for 0.5 s stops it.
        use = np.where((now - last_cmd)[:, None] > 0.5, 0.0, cmd)
        act += (use - act) * min(h / tau, 1.0)
        v = act[:, 0] + noise * rng.standard_normal(n)
        w = act[:, 1] + noise * rng.standard_normal(n)
        poses[:, 0] += h * v * np.cos(poses[:, 2])
        poses[:, 1] += h * v * np.sin(poses[:, 2])
        poses[:, 2] += h * w
        if k % 2 == 0:
            rec_t.append(now)
            rec_p.append(poses.copy())
            silent = "odom_stop_file" in cfg and os.path.exists(cfg["odom_stop_file"])
            for i in range(0 if silent else n):
                # Odometry in the robot's own frame: its origin is the start pose.
                c, s = math.cos(start[i, 2]), math.sin(start[i, 2])
                dx, dy = poses[i, 0] - start[i, 0], poses[i, 1] - start[i, 1]
                m = Odometry()
                _stamp(m, now)
                m.header.frame_id = "odom"
                m.child_frame_id = "base_link"
                m.pose.pose.position.x = c * dx + s * dy + odom_noise * rng.standard_normal()
                m.pose.pose.position.y = -s * dx + c * dy + odom_noise * rng.standard_normal()
                yaw = poses[i, 2] - start[i, 2]
                m.pose.pose.orientation.z = math.sin(yaw / 2)
                m.pose.pose.orientation.w = math.cos(yaw / 2)
                m.twist.twist.linear.x = float(act[i, 0])
                m.twist.twist.angular.z = float(act[i, 1])
                pubs[i].publish(m)
        k += 1
        time.sleep(max(0.0, t0 + k * dt - time.time()))
    running.clear()
    thread.join()
    np.savez(
        cfg["out"],
        time=np.array(rec_t),
        poses=np.array(rec_p).reshape(-1, n, 3),
        target=np.array(tgt).reshape(-1, 4),
        commands=np.array(cmds).reshape(-1, 4),
        views=np.array(json.dumps(views)),
    )


def target(cfg: dict) -> None:
    node = rclpy.create_node("target")
    kind = cfg.get("type", "pose")
    pub = node.create_publisher(
        PoseStamped if kind == "pose" else PointStamped, "/target/pose", qos_profile_sensor_data
    )
    x0, y0 = cfg.get("start", [0.0, 0.0])
    hd, sp = cfg.get("heading", 0.0), cfg.get("speed", 0.0)
    dt = 1.0 / cfg.get("rate", 20.0)
    t0 = time.time()
    k = 0
    while not STOP and time.time() - t0 < cfg.get("duration", 60.0):
        now = time.time()
        x, y = x0 + sp * math.cos(hd) * (now - t0), y0 + sp * math.sin(hd) * (now - t0)
        if kind == "pose":
            m = PoseStamped()
            m.pose.position.x, m.pose.position.y = x, y
            m.pose.orientation.z, m.pose.orientation.w = math.sin(hd / 2), math.cos(hd / 2)
        else:
            m = PointStamped()
            m.point.x, m.point.y = x, y
        _stamp(m, now)
        m.header.frame_id = cfg.get("frame", "map")
        pub.publish(m)
        k += 1
        time.sleep(max(0.0, t0 + k * dt - time.time()))


def publish(cfg: dict) -> None:
    node = rclpy.create_node("hostile")
    specs = cfg["publishers"]
    pubs = []
    for spec in specs:
        kind = spec["type"]
        if kind == "twist":
            pubs.append(node.create_publisher(Twist, spec["topic"], RELIABLE))
        elif kind == "odom":
            pubs.append(node.create_publisher(Odometry, spec["topic"], qos_profile_sensor_data))
        else:
            pubs.append(node.create_publisher(PoseStamped, spec["topic"], qos_profile_sensor_data))
    dt = 1.0 / cfg.get("rate", 20.0)
    t0 = time.time()
    k = 0
    while not STOP and time.time() - t0 < cfg.get("duration", 10.0):
        for spec, pub in zip(specs, pubs, strict=True):
            kind, vals = spec["type"], [float(v) for v in spec.get("values", [])]
            if kind == "twist":
                m = Twist()
                m.linear.x, m.angular.z = vals[0], vals[1]
            else:
                m = Odometry() if kind == "odom" else PoseStamped()
                pose = m.pose.pose if kind == "odom" else m.pose
                pose.position.x, pose.position.y = vals[0], vals[1]
                pose.orientation.x, pose.orientation.y = vals[2], vals[3]
                pose.orientation.z, pose.orientation.w = vals[4], vals[5]
                _stamp(m, time.time() + spec.get("stamp_offset", 0.0))
                m.header.frame_id = spec.get("frame", "odom")
            pub.publish(m)
        k += 1
        time.sleep(max(0.0, t0 + k * dt - time.time()))


def main() -> None:
    signal.signal(signal.SIGTERM, _on_term)
    signal.signal(signal.SIGINT, _on_term)
    kind, cfg = sys.argv[1], json.loads(sys.argv[2])
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    {"robots": robots, "target": target, "publish": publish}[kind](cfg)
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
