r"""``encircle world --ros2``: the world as a ROS 2 simulator (real time).

For each vehicle i it takes ``/r<i>/cmd_vel`` (``geometry_msgs/Twist``, reliable)
and publishes ``/r<i>/odom`` (``nav_msgs/Odometry``, sensor-data QoS, in frame
``odom``, which is the team frame: every robot's odometry starts at the origin
of the team, so agents need no ``--transform``); the target on ``/target/pose``
(``geometry_msgs/PoseStamped`` in ``map``, the true target: a leader's own
detector noise is the robot's business) and the simulation time on ``/clock``
(``rosgraph_msgs/Clock``). The plant is the runtime world's: the unicycles (4)
integrated exactly between commands (:func:`encircle.vehicles.arc_step`, on the
``dt`` grid, each step at wall time ``start + s dt``), the initial poses of the
simulator's draws for the run's seed, and the same watchdog (a vehicle whose
commands stop for ``stale_ticks`` sample periods is stopped).

A command is applied only if it is finite (else refused, ``nonfinite``), clipped to
the world's bounds (counted), at most :data:`FLOOD` per sample period
(more are refused, ``flood``), and while the vehicle's ``cmd_vel`` has one
publisher: with two or more (someone else speaks for the vehicle) the vehicle is
stopped and the commands refused (``publisher``) until one is left. Messages of
another type on a ``cmd_vel`` are found in the ROS graph (``type``). ``/tf`` is not
published: ``tf2_msgs`` is not available as a wheel. With ``--mcap`` every message
it publishes is also written to a ROS 2 bag (:mod:`~encircle.runtime.ros2.bag`).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock

from ...errors import ScenarioError
from ...layout import POSE
from ...plan import draw_trials, make_plan, time_grid
from ...scenario import Scenario
from ...vehicles import arc_step
from ..agent import check_supported
from ..clock import write_json
from ..config import RuntimeConfig
from .agent import COMMAND_QOS, GRAPH_CHECK, SPIN_TIMEOUT, check_ros2_supported, ros_init
from .frames import Refusals, Ros2Options, bound_command, quaternion_of

__all__ = ["FLOOD", "RosWorld", "run_ros2_world"]

#: Commands a vehicle may send per sample period; more are refused as a flood.
FLOOD = 10


def _stamp(msg: Any, t: float) -> None:
    """A ``builtin_interfaces/Time`` of ``t`` s, to the nearest ns (the bag's log time)."""
    msg.sec, msg.nanosec = divmod(round(t * 1e9), 1_000_000_000)


class RosWorld:
    """The simulated team on ROS 2 (module docstring)."""

    def __init__(self, scenario: Scenario, config: RuntimeConfig, node: Any, log: Any) -> None:
        sc = self.sc = scenario
        plan = make_plan(sc)
        grid = time_grid(sc)
        self.node, self.log = node, log
        self.n = n = sc.vehicles.count
        self.dt, self.time, self.n_steps = grid.dt, grid.time, grid.n_steps
        self.period = sc.sample_period
        seed = sc.seed if config.seed is None else int(config.seed)
        self.pose = draw_trials(plan, grid, seed, 0, 1).state[0, :, POSE].copy()
        self.initial = self.pose.copy()
        self.steps_done = 0
        self.ts = plan.target.evaluate(grid.time)
        vp = plan.vehicle
        self.v_limit = min(config.max_speed, math.inf if vp.v_max is None else vp.v_max)
        self.omega_limit = min(
            config.max_turn_rate, math.inf if vp.omega_max is None else vp.omega_max
        )
        self.stale = config.stale(sc) * self.period
        self.lock = threading.Lock()
        self.cmd = np.zeros((n, 2))
        self.cmd_wall = np.full(n, -math.inf)
        self.in_period = np.zeros(n, dtype=int)
        self.period_index = np.zeros(n, dtype=int)
        self.crowded = np.zeros(n, dtype=bool)
        self.clipped = np.zeros(n, dtype=int)
        self.refusals = Refusals(lambda line: log(f"[world] {line}"))
        self.stopped = np.zeros(n, dtype=bool)
        self.events: list[dict[str, Any]] = []
        self.start_wall = 0.0
        self.odom = []
        self.cmd_topics = []
        for i in range(n):
            ns = f"/r{i + 1}"
            self.odom.append(node.create_publisher(Odometry, f"{ns}/odom", qos_profile_sensor_data))
            self.cmd_topics.append(f"{ns}/cmd_vel")
            node.create_subscription(
                Twist, f"{ns}/cmd_vel", lambda m, i=i: self._on_cmd(i, m), COMMAND_QOS
            )
        self.target = node.create_publisher(PoseStamped, "/target/pose", qos_profile_sensor_data)
        self.clock = node.create_publisher(Clock, "/clock", 10)
        self.next_graph = 0.0
        self._types_said: set[str] = set()
        #: The run as a ROS 2 bag (``--mcap``), or None.
        self.bag: Any = None

    def event(self, what: str, **info: Any) -> None:
        self.events.append({"event": what, **info})
        self.log(f"[world] {what} " + " ".join(f"{k}={v}" for k, v in info.items()))

    def _on_cmd(self, i: int, msg: Any) -> None:
        v, omega = msg.linear.x, msg.angular.z
        topic = self.cmd_topics[i]
        # The sender of a message is in the graph before its data arrives: counted here,
        # a second publisher is never acted on, not even before the periodic check.
        publishers = self.node.count_publishers(topic)
        with self.lock:
            if publishers > 1:
                self.crowded[i] = True
            if self.crowded[i]:
                self.refusals.refuse("publisher", topic, f"{publishers} publishers")
                return
            now = time.time()
            p = math.floor((now - self.start_wall) / self.period)
            if p != self.period_index[i]:
                self.period_index[i], self.in_period[i] = p, 0
            self.in_period[i] += 1
            if self.in_period[i] > FLOOD:
                self.refusals.refuse("flood", topic, f"over {FLOOD} commands in a period")
                return
            vc, wc, why = bound_command(v, omega, self.v_limit, self.omega_limit)
            if why == "nonfinite":
                self.refusals.refuse("nonfinite", topic, "a NaN or infinite command")
                return
            if why == "clipped":
                self.clipped[i] += 1
            self.cmd[i] = (vc, wc)
            self.cmd_wall[i] = now

    def check_graph(self) -> None:
        for i, topic in enumerate(self.cmd_topics):
            infos = self.node.get_publishers_info_by_topic(topic)
            twist = [x for x in infos if x.topic_type == "geometry_msgs/msg/Twist"]
            for x in infos:
                if x.topic_type != "geometry_msgs/msg/Twist" and topic not in self._types_said:
                    self._types_said.add(topic)
                    self.refusals.refuse("type", topic, f"{x.topic_type} from {x.node_name}")
            with self.lock:
                crowded = len(twist) > 1
                if crowded != self.crowded[i]:
                    self.event("cmd_publishers", vehicle=i + 1, count=len(twist))
                self.crowded[i] = crowded
                if crowded:
                    self.cmd[i] = 0.0

    def step(self, s: int, wall: float) -> None:
        """Publish step ``s``'s state, then integrate to ``s + 1`` with the held commands."""
        t = float(self.time[s])
        clock = Clock()
        _stamp(clock.clock, t)
        self.clock.publish(clock)
        t_ns = round(t * 1e9)
        if self.bag is not None:
            self.bag.write("/clock", clock, t_ns)
        stamp = self.node.get_clock().now().to_msg()
        for i in range(self.n):
            m = Odometry()
            m.header.stamp = stamp
            m.header.frame_id = "odom"
            m.child_frame_id = f"r{i + 1}/base_link"
            m.pose.pose.position.x, m.pose.pose.position.y = map(float, self.pose[i, :2])
            q = quaternion_of(float(self.pose[i, 2]))
            o = m.pose.pose.orientation
            o.x, o.y, o.z, o.w = q
            m.twist.twist.linear.x, m.twist.twist.angular.z = map(float, self.cmd[i])
            self.odom[i].publish(m)
            if self.bag is not None:
                self.bag.write(f"/r{i + 1}/odom", m, t_ns)
        tgt = PoseStamped()
        tgt.header.stamp = stamp
        tgt.header.frame_id = "map"
        tgt.pose.position.x, tgt.pose.position.y = map(float, self.ts.r[s])
        q = quaternion_of(float(self.ts.theta[s]))
        tgt.pose.orientation.x, tgt.pose.orientation.y = q[0], q[1]
        tgt.pose.orientation.z, tgt.pose.orientation.w = q[2], q[3]
        self.target.publish(tgt)
        if self.bag is not None:
            self.bag.write("/target/pose", tgt, t_ns)
        with self.lock:
            stale = wall - self.cmd_wall > self.stale
            for j in np.flatnonzero(stale != self.stopped).tolist():
                self.event("vehicle_stopped" if stale[j] else "vehicle_resumed", vehicle=j + 1)
            self.stopped = stale
            held = np.where(stale[:, None] | self.crowded[:, None], 0.0, self.cmd)
        self.pose = arc_step(self.pose, held[:, 0], held[:, 1], self.dt)
        self.steps_done = s + 1

    def summary(self) -> dict[str, Any]:
        last = min(self.steps_done, self.n_steps)  # the state's step: final_pose is at it
        return {
            "ros2": {
                "rejected": self.refusals.as_dict(),
                "commands_clipped": {str(i + 1): int(c) for i, c in enumerate(self.clipped)},
            },
            "events": self.events,
            "initial_pose": self.initial.tolist(),
            "final_time": float(self.time[last]),
            "final_target": [float(x) for x in self.ts.r[last]],
            "final_pose": self.pose.tolist(),
        }


def run_ros2_world(
    scenario: Scenario,
    config: RuntimeConfig,
    opts: Ros2Options,
    summary: str | None = None,
    mcap: str | None = None,
) -> dict[str, Any]:
    """Simulate the team on ROS 2 in real time for the scenario's duration (module
    docstring); returns the summary (also written to ``summary``). ``mcap``: also write
    every published odometry, target and clock message there as a ROS 2 bag
    (:class:`~encircle.runtime.ros2.bag.RosBag`)."""
    check_supported(scenario)
    check_ros2_supported(scenario)
    stop: list[int] = []
    old = {
        s: signal.signal(s, lambda n, f: stop.append(n)) for s in (signal.SIGINT, signal.SIGTERM)
    }
    ctx = ros_init(opts)
    node = rclpy.create_node("encircle_world", context=ctx)
    world = RosWorld(scenario, config, node, lambda line: print(line, file=sys.stderr, flush=True))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        try:
            while spinning.is_set():
                executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        except ExternalShutdownException:
            pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        if mcap is not None:
            from .bag import RosBag

            try:
                world.bag = RosBag(mcap)
            except OSError as exc:
                raise ScenarioError("--mcap", f"cannot write {mcap!r} ({exc.strerror})") from None
        world.start_wall = start = time.time()
        world.cmd_wall[:] = start  # the watchdog counts from the start
        world.event("started", vehicles=world.n)
        for s in range(world.n_steps + 1):
            if stop:
                world.event("stop", signal=stop[0], step=s)
                break
            wall = time.time()
            if wall >= world.next_graph:
                world.next_graph = wall + GRAPH_CHECK
                world.check_graph()
            world.step(s, wall)
            time.sleep(max(0.0, start + (s + 1) * world.dt - time.time()))
        else:
            world.event("finished", steps=world.n_steps + 1)
        out = world.summary()
        out["stopped"] = f"signal-{stop[0]}" if stop else "done"
        if summary is not None:
            write_json(summary, out)
        return out
    finally:
        if world.bag is not None:
            world.bag.close()
        spinning.clear()
        thread.join(timeout=2.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for sig, h in old.items():
            signal.signal(sig, h)
