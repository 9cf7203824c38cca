r"""What an agent makes of ROS 2 messages, without ROS: frames, checks, refusals.

Frames
------
Consensus needs one common frame, the **team frame** (``--team-frame``, by
default ``map``). A robot's pose arrives in the robot's own frame (the
``frame_id`` of its ``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``,
``--frame``, by default ``odom``), whose origin is where the robot's odometry
started. :class:`Frame` is the planar rigid transform from that frame to the
team frame, the pose :math:`(x_0, y_0, \psi)` of the robot frame's origin in
the team frame:

.. math::

    p_{team} = R(\psi)\, p + (x_0, y_0), \qquad \theta_{team} = \theta + \psi .

A target message must be in the team frame itself.

Checks
------
A pose or target message is acted on only if it passes :func:`check_stamped`
(its frame, finite numbers, a plausible position and a unit quaternion, a
stamp not older than the staleness bound and later than the last one
accepted). Every refusal is counted by reason in a :class:`Refusals` (the ROS
side's counterpart of the Zenoh side's ``rejected``), which logs the first of
each reason and topic as one line.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

from ...errors import ScenarioError

__all__ = [
    "FUTURE_SKEW",
    "POSITION_BOUND",
    "ROS_REJECT_REASONS",
    "Frame",
    "Refusals",
    "Ros2Options",
    "TargetTrack",
    "bound_command",
    "check_stamped",
    "planar_yaw",
    "quaternion_of",
]

#: Largest |x|, |y| of a plausible pose or target position, m.
POSITION_BOUND = 1.0e5
#: A unit quaternion within this of norm 1 (anything else is not an orientation).
UNIT_TOLERANCE = 1.0e-3
#: A stamp may be at most this far ahead of the receiver's clock, s.
FUTURE_SKEW = 0.5

#: Why a ROS message is refused (the keys of the ``ros2.rejected`` counter).
ROS_REJECT_REASONS = (
    "nonfinite",  # NaN or infinity in a pose, target or command
    "range",  # a position beyond POSITION_BOUND, or an orientation that is not a unit quaternion
    "frame",  # a frame_id other than the one configured
    "out_of_order",  # a stamp not later than the last one accepted on the topic
    "stale",  # a stamp older than the staleness bound on arrival
    "future",  # a stamp more than FUTURE_SKEW ahead of the receiver's clock
    "type",  # a publisher of another message type on the topic
    "flood",  # commands arriving faster than a vehicle's rate limit
    "publisher",  # a second publisher on a vehicle's command topic
)

PoseType = Literal["odom", "pose"]
TargetType = Literal["pose", "point"]


def planar_yaw(qx: float, qy: float, qz: float, qw: float) -> float | None:
    r"""The heading of a quaternion about the vertical axis, rad; ``None`` if not a unit one.

    :math:`\psi = \operatorname{atan2}(2(q_w q_z + q_x q_y),\ 1 - 2(q_y^2 + q_z^2))`.
    """
    if abs(math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) - 1.0) > UNIT_TOLERANCE:
        return None
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quaternion_of(yaw: float) -> tuple[float, float, float, float]:
    """The unit quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` about the vertical axis."""
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


@dataclass(frozen=True)
class Frame:
    """The planar transform from a robot's frame to the team frame (module docstring).

    Attributes
    ----------
    x, y : float
        Position of the robot frame's origin in the team frame, m.
    yaw : float
        Rotation of the robot frame in the team frame, rad.
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Frame:
        """``"X,Y,YAW"`` (m, m, rad), as ``--transform`` takes it."""
        parts = text.split(",")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise ScenarioError(
                "--transform", f"got {text!r}, expected X,Y,YAW (three finite numbers: m, m, rad)"
            )
        return cls(*values)

    def apply(self, x: float, y: float, theta: float) -> tuple[float, float, float]:
        """A pose of the robot frame in the team frame, ``(x, y, theta)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (self.x + c * x - s * y, self.y + s * x + c * y, theta + self.yaw)

    def text(self) -> str:
        return f"{self.x!r},{self.y!r},{self.yaw!r}"


@dataclass
class Refusals:
    """The ROS side's refusals, counted by reason (:data:`ROS_REJECT_REASONS`).

    ``log`` receives one line for the first refusal of each reason on each
    topic (a flood of bad messages is counted, not logged message by message).
    """

    log: Callable[[str], None]
    counts: Counter[str] = field(
        default_factory=lambda: Counter(dict.fromkeys(ROS_REJECT_REASONS, 0))
    )
    _said: set[tuple[str, str]] = field(default_factory=set)

    def refuse(self, reason: str, topic: str, detail: str) -> None:
        assert reason in ROS_REJECT_REASONS, reason
        self.counts[reason] += 1
        if (reason, topic) not in self._said:
            self._said.add((reason, topic))
            self.log(f"refused {reason} on {topic}: {detail} (further ones counted)")

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)


def check_stamped(
    topic: str,
    frame_id: str,
    expected_frame: str,
    stamp: float,
    now: float,
    last_stamp: float,
    stale: float,
    numbers: Sequence[float],
    position: tuple[float, float],
) -> tuple[str, str] | None:
    """Why a stamped pose or point is refused, as ``(reason, detail)``; ``None`` to accept it.

    Parameters
    ----------
    topic : str
        Its topic (for the detail).
    frame_id, expected_frame : str
        Its header's frame and the one configured.
    stamp, now, last_stamp : float
        Its header's stamp, the receiver's clock and the stamp of the last message
        accepted on the topic (``-inf`` before the first), s.
    stale : float
        Largest age accepted, s.
    numbers : sequence of float
        Every number it carries.
    position : (float, float)
        Its position, m.
    """
    if frame_id != expected_frame:
        return "frame", f"{topic}: frame_id {frame_id!r}, expected {expected_frame!r}"
    if not all(math.isfinite(v) for v in numbers) or not math.isfinite(stamp):
        return "nonfinite", f"{topic}: a NaN or infinite number"
    if max(abs(position[0]), abs(position[1])) > POSITION_BOUND:
        return "range", f"{topic}: position {position}, expected within {POSITION_BOUND:g} m"
    if stamp <= last_stamp:
        return "out_of_order", f"{topic}: stamp {stamp:.6f} not after {last_stamp:.6f}"
    if stamp > now + FUTURE_SKEW:
        return "future", f"{topic}: stamp {stamp - now:.3f} s ahead of the clock"
    if now - stamp > stale:
        return "stale", f"{topic}: {now - stamp:.3f} s old, expected at most {stale:g} s"
    return None


class TargetTrack:
    r"""The target's velocity, heading and turn rate from its stamped positions.

    The velocity is the difference quotient over the newest position and the
    oldest one kept within ``window`` s of it (a line is measured exactly); the
    heading is the message's own (``geometry_msgs/PoseStamped``) or, for a
    point, the velocity's direction while the target moves faster than
    ``still`` m/s (else the last one); the turn rate is the heading's
    difference quotient over the same samples.
    """

    def __init__(self, window: float, still: float = 1e-3) -> None:
        self.window = window
        self.still = still
        self.samples: list[tuple[float, float, float, float]] = []  # stamp, x, y, heading
        self.heading = 0.0

    def add(self, stamp: float, x: float, y: float, heading: float | None) -> None:
        if heading is None:
            heading = self.heading
            if self.samples:
                t0, x0, y0, _ = self.samples[0]
                if stamp > t0:
                    vx, vy = (x - x0) / (stamp - t0), (y - y0) / (stamp - t0)
                    if math.hypot(vx, vy) > self.still:
                        heading = math.atan2(vy, vx)
        self.heading = heading
        self.samples.append((stamp, x, y, heading))
        while len(self.samples) > 2 and stamp - self.samples[1][0] >= self.window:
            self.samples.pop(0)

    def state(self) -> tuple[tuple[float, float], tuple[float, float], float, float]:
        """``(r, v, theta, omega)`` of the newest sample (zero rates before two samples)."""
        t1, x1, y1, h1 = self.samples[-1]
        t0, x0, y0, h0 = self.samples[0]
        if t1 <= t0:
            return (x1, y1), (0.0, 0.0), h1, 0.0
        dt = t1 - t0
        turn = math.remainder(h1 - h0, 2.0 * math.pi) / dt
        return (x1, y1), ((x1 - x0) / dt, (y1 - y0) / dt), h1, turn


@dataclass(frozen=True)
class Ros2Options:
    """How an agent meets its robot on ROS 2 (``encircle agent --ros2``, ``docs/ros2.md``).

    Attributes
    ----------
    namespace : str
        The agent node's namespace, e.g. ``/r1`` (its topics ``odom``, ``pose``,
        ``cmd_vel`` are relative, so they live under it).
    pose_type : {"odom", "pose"}
        The own pose from ``odom`` (``nav_msgs/Odometry``) or from ``pose``
        (``geometry_msgs/PoseStamped``, e.g. motion capture).
    target_type : {"pose", "point"}
        A leader's target on ``/target/pose`` as ``geometry_msgs/PoseStamped`` or
        ``geometry_msgs/PointStamped``.
    stamped : bool
        Publish ``geometry_msgs/TwistStamped`` rather than ``Twist`` on ``cmd_vel``.
    frame : str
        The ``frame_id`` the own pose must carry (the robot's frame).
    team_frame : str
        The team frame: the target's ``frame_id``, and the frame of ``transform``.
    transform : Frame
        The robot frame in the team frame.
    stale : float or None
        A pose or target older than this (s, by its header stamp) is not acted on;
        ``None``: two sample periods.
    base_frame : str
        ``header.frame_id`` of a ``TwistStamped`` command.
    ros_args : tuple of str
        Arguments for ROS (``-r odom:=/r1/odometry/filtered`` ...), as after ``--ros-args``.
    """

    namespace: str = ""
    pose_type: PoseType = "odom"
    target_type: TargetType = "pose"
    stamped: bool = False
    frame: str = "odom"
    team_frame: str = "map"
    transform: Frame = field(default_factory=Frame)
    stale: float | None = None
    base_frame: str = "base_link"
    ros_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.pose_type not in ("odom", "pose"):
            raise ScenarioError("--pose-type", f"got {self.pose_type!r}, expected odom or pose")
        if self.target_type not in ("pose", "point"):
            raise ScenarioError(
                "--target-type", f"got {self.target_type!r}, expected pose or point"
            )
        if self.stale is not None and not (math.isfinite(self.stale) and self.stale > 0):
            raise ScenarioError("--stale", f"got {self.stale!r}, expected a time > 0 s")
        ns = self.namespace
        if ns and not (
            ns.startswith("/")
            and all(p and (p[0].isalpha() or p[0] == "_") for p in ns[1:].split("/"))
            and all(c.isalnum() or c in "_/" for c in ns)
        ):
            raise ScenarioError(
                "--namespace",
                f"got {ns!r}, expected a ROS namespace like /r1 (segments of letters, digits "
                "and '_', not starting with a digit)",
            )
        for name in ("frame", "team_frame", "base_frame"):
            if not getattr(self, name):
                raise ScenarioError("--" + name.replace("_", "-"), "got '', expected a frame id")

    def staleness(self, sample_period: float) -> float:
        """The staleness bound in force, s."""
        return 2.0 * sample_period if self.stale is None else self.stale


def bound_command(
    v: float, omega: float, v_limit: float, omega_limit: float
) -> tuple[float, float, str | None]:
    """A command as it may go to a robot: ``(v, omega, why)``.

    A non-finite command becomes zero (``why = "nonfinite"``); a finite one is
    clipped to ``|v| <= v_limit``, ``|omega| <= omega_limit`` (``why = "clipped"``
    when that changed it); ``why`` is ``None`` for a command sent as it is.
    """
    if not (math.isfinite(v) and math.isfinite(omega)):
        return 0.0, 0.0, "nonfinite"
    vc = min(max(v, -v_limit), v_limit)
    wc = min(max(omega, -omega_limit), omega_limit)
    return vc, wc, None if (vc, wc) == (v, omega) else "clipped"
