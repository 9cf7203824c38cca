"""A run as a ROS 2 bag: MCAP with ``ros2msg`` schemas and CDR messages.

What rosbag2's MCAP storage writes, so that ``ros2 bag info``/``play``, Foxglove
and ``rosbags`` read it as a ROS 2 bag: one channel per topic, each message the
CDR bytes that ROS 2 puts on the wire (:func:`rclpy.serialization.serialize_message`
of the very message published), each schema the message definition with its
dependencies (``rosbags``' Jazzy type store), log and publish times in ns of the
run's (simulation) time.
"""

from __future__ import annotations

from typing import Any

from mcap.writer import Writer
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore

__all__ = ["RosBag", "ros_type"]


def ros_type(msg: Any) -> str:
    """A message's ROS 2 type name, e.g. ``nav_msgs/msg/Odometry``."""
    cls = type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


class RosBag:
    """Write messages to ``path`` as a ROS 2 bag in MCAP (module docstring)."""

    def __init__(self, path: str) -> None:
        self._fh = open(path, "wb")
        self._writer = Writer(self._fh)
        self._writer.start(profile="ros2", library="encircle")
        self._types = get_typestore(Stores.ROS2_JAZZY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Record ``msg`` (a ROS 2 message object) on ``topic`` at ``t_ns``."""
        channel = self._channels.get(topic)
        if channel is None:
            name = ros_type(msg)
            schema = self._schemas.get(name)
            if schema is None:
                text, _ = self._types.generate_msgdef(name, ros_version=2)
                schema = self._writer.register_schema(name, "ros2msg", text.encode())
                self._schemas[name] = schema
            channel = self._writer.register_channel(topic, "cdr", schema)
            self._channels[topic] = channel
        self._writer.add_message(channel, t_ns, serialize_message(msg), t_ns)

    def close(self) -> None:
        self._writer.finish()
        self._fh.close()
