r"""``encircle agent --ros2``: one vehicle's agent driving a ROS 2 robot.

The agent's team is the Zenoh team of :mod:`encircle.runtime` (its states to and
from its neighbours, signed on a secured team); its *world* is ROS 2:

* its pose from ``odom`` (``nav_msgs/Odometry``) or ``pose``
  (``geometry_msgs/PoseStamped``), sensor-data QoS, in the robot's frame
  (``--frame``), mapped to the team frame by the configured transform
  (:class:`~encircle.runtime.ros2.frames.Frame`);
* on a leader, the target from ``/target/pose`` (``geometry_msgs/PoseStamped`` or
  ``PointStamped``), sensor-data QoS, in the team frame; its velocity, heading and
  turn rate (Assumption 3) from the stamped positions
  (:class:`~encircle.runtime.ros2.frames.TargetTrack`);
* its command on ``cmd_vel`` (``geometry_msgs/Twist``, or ``TwistStamped``),
  reliable QoS.

Ticks are wall-clock instants :math:`k T_s` (``k = floor(time / T_s)``, the same on
every machine whose clock is synchronised), so that the neighbours' states of a
tick meet without a world. At each tick the agent takes the newest pose (and
target) that passed the checks of
:func:`~encircle.runtime.ros2.frames.check_stamped`, hands it to its
:class:`~encircle.runtime.agent.Agent` as the tick's observation and sends the
command the agent computes for that tick, bounded as the world bounds them.

It sends a zero command instead, and says why once, while it *holds*: no pose
within the staleness bound (``pose_stale``), on a leader no target
(``target_lost``), before it has heard every in-neighbour (``waiting_for_team``) or
when none of them is fresh any more (``team_lost``). A hold that lasts
``idle_timeout`` s (``startup_timeout`` s before the first tick) ends the run;
so do the scenario's duration (``done``), SIGINT and SIGTERM, each after a zero
command. An agent whose run is done says goodbye to its out-neighbours (a
``hello`` with ``ready = false``); one whose in-neighbours have all said it is done
too (agents started a little apart end a little apart, without a false alarm).
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped, PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from visualization_msgs.msg import Marker, MarkerArray

from ...errors import ScenarioError
from ...plan import make_plan
from ...scenario import Scenario
from ...vehicles import virtual_point
from ..agent import Agent, check_supported
from ..clock import MAX_SLEEP, NodeIO, write_json
from ..config import RuntimeConfig
from ..launch import agent_session, close_session
from ..messages import Message, Rejected, decode, key
from ..plausible import Plausibility
from .frames import (
    POSITION_BOUND,
    Refusals,
    Ros2Options,
    TargetTrack,
    bound_command,
    check_stamped,
    planar_yaw,
)

__all__ = ["COMMAND_QOS", "RosAgent", "check_ros2_supported", "ros_init", "run_ros2_agent"]

#: Commands: reliable, the last ten kept (what base drivers subscribe with).
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: Zero commands sent when the agent stops, and the wall s it then lets them go out.
STOP_REPEATS = 3
STOP_GRACE = 0.2
#: Wall s between the agent's diagnostics and markers (and once more when it stops).
VIEW_PERIOD = 1.0
#: Longest wait of the callbacks' thread for a message, s (bounds its shutdown).
SPIN_TIMEOUT = 0.05
#: Wall s between checks of the types published on the agent's topics.
GRAPH_CHECK = 1.0

#: How much faster than the virtual point's speed bound a neighbour's virtual point may
#: seem to move between two ticks (their poses' stamps are not the ticks' instants).
JITTER = 1.5

#: Exit status of an agent that stopped on a hold (its world or its team lost).
EXIT_LOST = 3


def check_ros2_supported(sc: Scenario) -> None:
    """Refuse what an agent on a ROS 2 robot cannot know, naming the key."""
    if sc.safety.enabled:
        raise ScenarioError(
            "safety.enabled",
            "got true with --ros2, expected false: the safety filter needs the world's "
            "proximity reports, which a ROS 2 robot does not send",
        )
    if sc.changing:
        raise ScenarioError(
            "graph.schedule",
            "a changing team with --ros2: the membership comes from the world's camera, "
            "which a ROS 2 robot does not have",
        )


class _CommandTap:
    """The agent's transport with its world taken off: its commands are kept for the
    robot (never published on Zenoh) and it does not subscribe to a Zenoh world's
    observations, clock or liveliness."""

    def __init__(self, net: Any, team: str, vehicle: int) -> None:
        self.net = net
        self.cmd_key = key(team, "cmd", vehicle)
        self.world_keys = (key(team, "obs", vehicle), key(team, "clock", 0))
        self.commands: list[bytes] = []

    def publish(self, key_expr: str, payload: bytes) -> None:
        if key_expr == self.cmd_key:
            self.commands.append(payload)
        else:
            self.net.publish(key_expr, payload)

    def subscribe(self, key_expr: str) -> None:
        if key_expr not in self.world_keys:
            self.net.subscribe(key_expr)

    def watch(self, key_expr: str) -> None:
        pass

    def __getattr__(self, name: str) -> Any:
        return getattr(self.net, name)


class RosAgent:
    """An :class:`~encircle.runtime.agent.Agent` whose world is a ROS 2 robot (module
    docstring). Single-threaded but for the ROS callbacks, which only check and store
    the newest pose and target under a lock.

    Parameters
    ----------
    scenario : Scenario
    vehicle : int
    config : RuntimeConfig
        Its team (the clock is real time whatever it says).
    opts : Ros2Options
    net : Transport
        Its Zenoh session.
    keyring : Keyring or None
    node : rclpy.node.Node
    log : callable
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle: int,
        config: RuntimeConfig,
        opts: Ros2Options,
        net: Any,
        keyring: Any,
        node: Any,
        log: Callable[[str], None],
    ) -> None:
        self.sc = scenario
        self.vehicle = vehicle
        self.config = config = replace(config, clock="realtime")
        self.opts = opts
        self.period = scenario.sample_period
        self.stale = opts.staleness(self.period)
        self.tap = _CommandTap(net, config.team, vehicle)
        self.keyring = keyring
        boot = time.time_ns()
        self.agent = Agent(scenario, vehicle, config, NodeIO(self.tap, boot, log, keyring))
        self._ros_ticks(self.agent)
        self.leader = self.agent.row.leader
        self.log = log
        self.node = node
        self.refusals = Refusals(lambda line: log(f"[agent {vehicle}] {line}"))
        vp = make_plan(scenario).vehicle
        self.v_limit = min(config.max_speed, math.inf if vp.v_max is None else vp.v_max)
        self.omega_limit = min(
            config.max_turn_rate, math.inf if vp.omega_max is None else vp.omega_max
        )
        self.lock = threading.Lock()
        self.pose: tuple[float, float, float, float] | None = None  # stamp, x, y, theta
        self.pose_last = -math.inf
        self.target = TargetTrack(window=self.period)
        self.target_stamp = -math.inf
        self.boot = boot
        self.seq = 0
        self.tick = -1
        self.first_tick: int | None = None
        self.hold: str | None = None
        self.hold_since = math.inf
        self.holds: Counter[str] = Counter()
        self.commands_sent = 0
        #: The tick of the last command that was not zero (-1: none).
        self.last_moving_tick = -1
        self.commands_clipped = 0
        self.commands_nonfinite = 0
        self.stopped: str | None = None
        self.start_wall = time.time()
        self.next_graph_check = 0.0
        self.next_view = 0.0
        self._types_said: set[tuple[str, str]] = set()
        #: In-neighbours that said their run is done.
        self.finished: set[int] = set()
        self.hello_keys = {key(config.team, "hello", j) for j in self.agent.row.in_neighbours}

        sensor = qos_profile_sensor_data
        if opts.pose_type == "odom":
            self.pose_topic = node.resolve_topic_name("odom")
            node.create_subscription(Odometry, "odom", self._on_odom, sensor)
            self.pose_msg = "nav_msgs/msg/Odometry"
        else:
            self.pose_topic = node.resolve_topic_name("pose")
            node.create_subscription(PoseStamped, "pose", self._on_pose, sensor)
            self.pose_msg = "geometry_msgs/msg/PoseStamped"
        self.target_topic = node.resolve_topic_name("/target/pose")
        if self.leader:
            if opts.target_type == "pose":
                node.create_subscription(PoseStamped, "/target/pose", self._on_target_pose, sensor)
                self.target_msg = "geometry_msgs/msg/PoseStamped"
            else:
                node.create_subscription(
                    PointStamped, "/target/pose", self._on_target_point, sensor
                )
                self.target_msg = "geometry_msgs/msg/PointStamped"
        msg_type = TwistStamped if opts.stamped else Twist
        self.cmd_topic = node.resolve_topic_name("cmd_vel")
        self.cmd_pub = node.create_publisher(msg_type, "cmd_vel", COMMAND_QOS)
        # What RViz and Foxglove show: the agent's health, and its view of the circle.
        self.diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.marker_pub = node.create_publisher(MarkerArray, "markers", 10)
        self.radius = float(scenario.formation.radius)
        self.offset = (float(scenario.vehicles.offset[0]), float(scenario.vehicles.offset[1]))

    @staticmethod
    def _ros_ticks(agent: Agent) -> None:
        """Fit the agent's checks to a ROS team: ticks are wall-clock ``floor(time / T_s)``
        (no run's last tick), positions are in the team's own frame (the arena is that of
        :data:`~encircle.runtime.ros2.frames.POSITION_BOUND`) and the target is the real
        one (not the scenario's path). A robot's own pose is checked by its stamps on the
        ROS side, not against the world's exact integration (odometry noise and the
        ticks' jitter would fail a robot driving at its limits); a neighbour's virtual
        point may move :data:`JITTER` times the virtual point's speed bound per tick
        (its poses are stamped up to a tick's jitter apart). The circle and the input
        bound stay as they are."""
        agent.last_tick = 2**63 - 1
        b = agent.plausible.bounds
        anywhere = np.array([[[-np.inf, -np.inf], [np.inf, np.inf]]])
        ros = replace(
            b, start=POSITION_BOUND, box=anywhere, v=math.inf, omega=math.inf,
            speed=JITTER * b.speed,
        )  # fmt: skip
        agent.plausible = Plausibility(ros)

    # ------------------------------------------------------------- ROS side
    def _clock(self) -> float:
        return float(self.node.get_clock().now().nanoseconds) * 1e-9

    def _check(
        self, topic: str, header: Any, expected: str, numbers: tuple[float, ...], last: float
    ) -> float | None:
        """The stamp of a message that passes the checks, else ``None`` (counted)."""
        stamp = header.stamp.sec + header.stamp.nanosec * 1e-9
        why = check_stamped(
            topic, header.frame_id, expected, stamp, self._clock(), last, self.stale, numbers,
            (numbers[0], numbers[1]),
        )  # fmt: skip
        if why is not None:
            self.refusals.refuse(why[0], topic, why[1])
            return None
        return stamp

    def _own_pose(self, header: Any, p: Any, q: Any) -> None:
        numbers = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        with self.lock:
            stamp = self._check(self.pose_topic, header, self.opts.frame, numbers, self.pose_last)
            if stamp is None:
                return
            yaw = planar_yaw(q.x, q.y, q.z, q.w)
            if yaw is None:
                self.refusals.refuse("range", self.pose_topic, "orientation not a unit quaternion")
                return
            self.pose_last = stamp
            self.pose = (stamp, *self.opts.transform.apply(p.x, p.y, yaw))

    def _on_odom(self, msg: Any) -> None:
        self._own_pose(msg.header, msg.pose.pose.position, msg.pose.pose.orientation)

    def _on_pose(self, msg: Any) -> None:
        self._own_pose(msg.header, msg.pose.position, msg.pose.orientation)

    def _target(self, header: Any, numbers: tuple[float, ...], heading: float | None) -> None:
        topic = self.target_topic
        with self.lock:
            stamp = self._check(topic, header, self.opts.team_frame, numbers, self.target_stamp)
            if stamp is None:
                return
            self.target_stamp = stamp
            self.target.add(stamp, numbers[0], numbers[1], heading)

    def _on_target_pose(self, msg: Any) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        yaw = planar_yaw(q.x, q.y, q.z, q.w)
        numbers = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        if yaw is None and all(math.isfinite(v) for v in numbers):
            self.refusals.refuse("range", self.target_topic, "orientation not a unit quaternion")
            return
        self._target(msg.header, numbers, yaw)

    def _on_target_point(self, msg: Any) -> None:
        p = msg.point
        self._target(msg.header, (p.x, p.y, p.z), None)

    def _check_types(self) -> None:
        """Count, once per publisher, a message of another type on the agent's topics
        (DDS never delivers it; the graph shows it)."""
        topics = [(self.pose_topic, self.pose_msg)]
        if self.leader:
            topics.append((self.target_topic, self.target_msg))
        for topic, want in topics:
            for info in self.node.get_publishers_info_by_topic(topic):
                if info.topic_type != want:
                    who = f"{info.node_namespace.rstrip('/')}/{info.node_name}:{info.topic_type}"
                    if (topic, who) not in self._types_said:
                        self._types_said.add((topic, who))
                        self.refusals.refuse(
                            "type", topic, f"{info.topic_type} from {who}, expected {want}"
                        )

    def send_twist(self, v: float, omega: float) -> None:
        if self.opts.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.header.frame_id = self.opts.base_frame
            twist = msg.twist
        else:
            msg = twist = Twist()
        twist.linear.x = float(v)
        twist.angular.z = float(omega)
        self.cmd_pub.publish(msg)

    # ------------------------------------------------------------- the ticks
    def start(self, mono: float) -> None:
        self.agent.start(mono)
        self.send_twist(0.0, 0.0)

    def _set_hold(self, why: str | None, wall: float) -> None:
        if why == self.hold:
            return
        if why is None:
            self.agent.event("resumed", tick=self.tick, after=self.hold)
        else:
            self.holds[why] += 1
            self.hold_since = wall
            self.agent.event("hold", reason=why, tick=self.tick)
        self.hold = why

    def _team_state(self, k: int) -> str | None:
        """``waiting_for_team`` before every in-neighbour is heard, ``team_lost`` when none
        is fresh, else ``None``."""
        nbrs = self.agent.row.in_neighbours
        if not nbrs:
            return None
        heard = self.agent.heard_hello | set(self.agent.neighbours)
        if not set(nbrs) <= heard and self.first_tick is None:
            return "waiting_for_team"
        ticks = [nb.tick for nb in self.agent.neighbours.values()]
        if not ticks or k - max(ticks) > self.agent.stale + 1:
            return "team_lost"
        return None

    def on_tick(self, k: int, wall: float, mono: float) -> None:
        """Tick ``k`` (at wall time ``k T_s``): observe, or hold."""
        self.tick = k
        if wall >= self.next_graph_check:
            self.next_graph_check = wall + GRAPH_CHECK
            self._check_types()
        now = self._clock()
        with self.lock:
            pose = self.pose
            target = self.target.state() if self.target.samples else None
            t_stamp = self.target_stamp
        team = self._team_state(k)
        why: str | None = None
        if pose is None or now - pose[0] > self.stale:
            why = "pose_stale"
        elif self.leader and (target is None or now - t_stamp > self.stale):
            why = "target_lost"
        if why is None and team != "waiting_for_team":
            if self.first_tick is None:
                self.first_tick = k
            assert pose is not None
            body: dict[str, Any] = {"pose": [pose[1], pose[2], pose[3]]}
            if self.leader:
                assert target is not None
                r, v, theta, omega = target
                body["meas"] = list(r)
                body["target"] = {"r": list(r), "v": list(v), "theta": theta, "omega": omega}
            self.seq += 1
            t = (k - self.first_tick) * self.period
            obs = Message("obs", self.config.team, 0, self.boot, self.seq, wall, k, t, body)
            self.agent.observe(obs, mono)
        self._set_hold(why or team, wall)
        if self.hold is not None:
            self.send_twist(0.0, 0.0)
            # Before its first tick an agent waits for its robot and team to appear.
            limit = (
                self.config.startup_timeout if self.first_tick is None else self.config.idle_timeout
            )
            if wall - self.hold_since > limit:
                self.stopped = self.hold
        elif (
            self.first_tick is not None and (k - self.first_tick) * self.period >= self.sc.duration
        ):
            self.stopped = "done"
        self.forward(mono)
        if wall >= self.next_view or self.stopped is not None:
            self.next_view = wall + VIEW_PERIOD
            self.publish_views(pose)

    def publish_views(self, pose: tuple[float, float, float, float] | None) -> None:
        r"""The agent's health as ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``
        and, once it has a pose, its view as ``visualization_msgs/MarkerArray`` on
        ``markers`` (team frame): its virtual point and, on a leader, the virtual target it
        estimates (its filter state :math:`x_i^c` plus the offset) with its enclosing
        position :math:`R_i` and the circle of radius :math:`\xi` round it."""
        stamp = self.node.get_clock().now().to_msg()
        st = DiagnosticStatus()
        st.name = f"encircle/agent {self.vehicle}"
        st.hardware_id = self.opts.namespace or "/"
        st.level = DiagnosticStatus.OK if self.hold is None else DiagnosticStatus.WARN
        st.message = "driving" if self.hold is None else self.hold
        values: dict[str, Any] = {
            "tick": self.tick,
            "leader": self.leader,
            "commands_sent": self.commands_sent,
            "commands_clipped": self.commands_clipped,
            "ros2_rejected": sum(self.refusals.counts.values()),
            "team_rejected": sum(self.agent.rejected.values()),
        }
        xc = self.agent.xc
        vobj: tuple[float, float] | None = None
        if xc is not None:
            vobj = (float(xc[0]) + self.offset[0], float(xc[1]) + self.offset[1])
            values["filter_x"], values["filter_y"] = float(xc[0]), float(xc[1])
        vv = None if pose is None else virtual_point(np.array(pose[1:]), *self.offset)
        if vv is not None and vobj is not None:
            # C1 as this leader sees it: its virtual point's distance to the virtual target
            # it estimates, less xi (the offset taken at the target's heading 0).
            values["radius_error"] = math.hypot(vv[0] - vobj[0], vv[1] - vobj[1]) - self.radius
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        diag = DiagnosticArray()
        diag.header.stamp = stamp
        diag.status = [st]
        self.diag_pub.publish(diag)
        if vv is None:
            return
        markers = MarkerArray()

        def marker(ident: int, kind: int, x: float, y: float, size: float) -> Any:
            m = Marker()
            m.header.stamp, m.header.frame_id = stamp, self.opts.team_frame
            m.ns, m.id, m.type, m.action = f"encircle/{self.vehicle}", ident, kind, Marker.ADD
            m.pose.position.x, m.pose.position.y = x, y
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = size
            m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.5, 0.9, 1.0
            markers.markers.append(m)
            return m

        marker(0, Marker.SPHERE, float(vv[0]), float(vv[1]), 0.08)
        if vobj is not None:
            rx, ry = float(self.agent.r_now[0]), float(self.agent.r_now[1])
            marker(1, Marker.SPHERE, vobj[0] + rx, vobj[1] + ry, 0.05)
            ring = marker(2, Marker.LINE_STRIP, vobj[0], vobj[1], 0.02)
            ring.points = [
                Point(x=self.radius * math.cos(a), y=self.radius * math.sin(a), z=0.0)
                for a in np.linspace(0.0, 2.0 * math.pi, 65)
            ]
        self.marker_pub.publish(markers)

    def forward(self, mono: float) -> None:
        """Send the agent's command of the current tick to the robot (bounded); drop
        any older one (it would act on an old pose)."""
        pending, self.tap.commands = self.tap.commands, []
        for payload in pending:
            try:
                if self.keyring is not None:
                    from ..keys import split_signed

                    payload = split_signed(payload)
                msg = decode(payload, self.tap.cmd_key, self.config.team)
            except Rejected as exc:
                # The agent's own arithmetic went non-finite: the robot stops.
                self.commands_nonfinite += 1
                self.agent.event("command_refused", tick=self.tick, detail=str(exc))
                self.send_twist(0.0, 0.0)
                continue
            if msg.tick != self.tick or self.hold is not None:
                continue
            v, omega, why = bound_command(
                msg.body["v"], msg.body["omega"], self.v_limit, self.omega_limit
            )
            if why == "clipped":
                self.commands_clipped += 1
            self.send_twist(v, omega)
            self.commands_sent += 1
            if (v, omega) != (0.0, 0.0):
                self.last_moving_tick = self.tick

    def receive(self, key_expr: str, payload: bytes, mono: float) -> None:
        """A message from the team. An in-neighbour's ``hello`` with ``ready = false``
        after its states is its goodbye (its run is done); once every in-neighbour has
        said it, this agent's run is done too (not its team lost)."""
        row = self.agent.row
        if key_expr not in self.hello_keys or not self.agent.started:
            self.agent.handle(key_expr, payload, mono)
            return
        msg = self.agent.accept(key_expr, payload)
        if msg is None:
            return
        if msg.body["ready"] or msg.src not in self.agent.neighbours:
            # Not a goodbye: a neighbour that has not begun yet says whether it is ready.
            self.agent.heard_hello.add(msg.src)
            return
        if msg.src not in self.finished:
            self.finished.add(msg.src)
            self.agent.event("neighbour_done", neighbour=msg.src, tick=self.tick)
        if self.finished >= set(row.in_neighbours) and self.stopped is None:
            self.stopped = "done"

    def stop(self) -> None:
        """The zero command, repeated (it must reach the robot whatever was queued); after
        the run's end, the goodbye to the out-neighbours."""
        for _ in range(STOP_REPEATS):
            self.send_twist(0.0, 0.0)
            if self.stopped == "done":
                self.agent.send("hello", self.vehicle, -1, 0.0, {"ready": False})
        time.sleep(STOP_GRACE)

    def summary(self) -> dict[str, Any]:
        out = self.agent.summary()
        out["ros2"] = {
            "rejected": self.refusals.as_dict(),
            "holds": dict(self.holds),
            "commands_sent": self.commands_sent,
            "commands_clipped": self.commands_clipped,
            "commands_nonfinite": self.commands_nonfinite,
            "last_moving_tick": self.last_moving_tick,
            "stopped": self.stopped,
            "first_tick": self.first_tick,
            "topics": {"pose": self.pose_topic, "cmd_vel": self.cmd_topic}
            | ({"target": self.target_topic} if self.leader else {}),
        }
        return out


def ros_init(opts: Ros2Options) -> Any:
    """A ROS context of our own (no signal handlers: the agent stops the robot first)."""
    from rclpy.context import Context

    ctx = Context()
    try:
        rclpy.init(
            args=["encircle", "--ros-args", *opts.ros_args],
            context=ctx,
            signal_handler_options=SignalHandlerOptions.NO,
        )
    except Exception as exc:  # rclpy reports bad --ros-args as RCLError and others
        raise ScenarioError("--ros-args", f"refused by ROS: {str(exc).splitlines()[0]}") from None
    return ctx


def run_ros2_agent(
    scenario: Scenario,
    vehicle: int,
    config: RuntimeConfig,
    opts: Ros2Options,
    summary: str | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run vehicle ``vehicle``'s agent on a ROS 2 robot until the run ends (module docstring).

    Returns the agent's summary (also written to ``summary``); its ``ros2.stopped``
    says why it ended: ``done``, ``signal-<n>`` or the hold that lasted too long.
    """
    check_supported(scenario)
    check_ros2_supported(scenario)
    say = log or _stderr
    stop_signal: list[int] = []

    def on_signal(signum: int, frame: Any) -> None:
        stop_signal.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    net, keys = agent_session(scenario, vehicle, config)
    ctx = node = executor = ros = spin = None
    spinning = threading.Event()
    try:
        ctx = ros_init(opts)
        node = rclpy.create_node(
            f"encircle_agent_{vehicle}", namespace=opts.namespace or None, context=ctx
        )
        ros = RosAgent(scenario, vehicle, config, opts, net, keys, node, say)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        spinning.set()
        spin = threading.Thread(target=_spin, args=(executor, spinning), daemon=True)
        spin.start()
        _loop(ros, net, stop_signal)
        return ros.summary()
    finally:
        if ros is not None:
            ros.stop()
            if summary is not None:
                write_json(summary, ros.summary())
        if executor is not None:
            # The callbacks' thread ends before the executor and the node go.
            spinning.clear()
            if spin is not None:
                spin.join(timeout=2.0)
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if ctx is not None:
            rclpy.try_shutdown(context=ctx)
        close_session(net)
        for s, h in old.items():
            signal.signal(s, h)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _spin(executor: Any, spinning: threading.Event) -> None:
    """The ROS callbacks, until ``spinning`` is cleared."""
    with contextlib.suppress(ExternalShutdownException):
        while spinning.is_set():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)


def _loop(ros: RosAgent, net: Any, stop_signal: list[int]) -> None:
    """Drive the agent: its messages and deadlines, and the ticks on the wall clock."""
    agent = ros.agent
    period = ros.period
    mono = time.monotonic
    ros.start(mono())
    next_k = math.floor(time.time() / period) + 1
    while True:
        if stop_signal:
            ros.stopped = f"signal-{stop_signal[0]}"
            agent.event("stop", signal=stop_signal[0], tick=ros.tick)
            return
        wall = time.time()
        if wall >= next_k * period:
            k = math.floor(wall / period)
            ros.on_tick(k, wall, mono())
            next_k = k + 1
            if ros.stopped is not None:
                agent.event("stop", reason=ros.stopped, tick=ros.tick)
                return
        wake = agent.poll(mono())
        ros.forward(mono())
        until_tick = next_k * period - time.time()
        timeout = min(max(min(wake - mono(), until_tick), 0.0), MAX_SLEEP)
        item = net.receive(timeout)
        if item is not None:
            ros.receive(item[0], item[1], mono())
            ros.forward(mono())
        if ros.stopped is not None:
            agent.event("stop", reason=ros.stopped, tick=ros.tick)
            return
        if agent.done:
            # The agent's own end (its world silent for idle_timeout: no pose).
            ros.stopped = ros.hold or "world_silent"
            agent.event("stop", reason=ros.stopped, tick=ros.tick)
            return
