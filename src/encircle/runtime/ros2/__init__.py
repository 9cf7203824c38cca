"""ROS 2 for the runtime: agents that drive ROS 2 robots.

* :mod:`~encircle.runtime.ros2.frames`: what the agent makes of ROS messages
  without ROS: the robot-frame to team-frame transform, planar poses from
  quaternions, the checks of an incoming pose and their refusal counter
  (no ``rclpy`` needed);
* :mod:`~encircle.runtime.ros2.agent`: ``encircle agent --ros2``: the agent's
  world is ROS 2 (its pose from ``odom`` or a pose topic, a leader's target from a
  topic, its command on ``cmd_vel``), its team stays on Zenoh.

Importing this package imports neither ``rclpy`` nor any ROS message package;
:mod:`~encircle.runtime.ros2.agent` does (install the ``ros2`` extra). See
``docs/ros2.md``.
"""
