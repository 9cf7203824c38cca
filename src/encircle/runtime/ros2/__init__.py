"""ROS 2 for the runtime: agents that drive ROS 2 robots, and a ROS 2 simulator.

* :mod:`~encircle.runtime.ros2.frames`: what the agent makes of ROS messages
  without ROS: the robot-frame to team-frame transform, planar poses from
  quaternions, the checks of an incoming pose and their refusal counter
  (no ``rclpy`` needed);
* :mod:`~encircle.runtime.ros2.agent`: ``encircle agent --ros2``: the agent's
  world is ROS 2 (its pose from ``odom`` or a pose topic, a leader's target from a
  topic, its command on ``cmd_vel``), its team stays on Zenoh;
* :mod:`~encircle.runtime.ros2.world`: ``encircle world --ros2``: the team simulated
  in real time as ROS 2 robots (``cmd_vel`` in; ``odom``, ``/target/pose``, ``/clock`` out);
* :mod:`~encircle.runtime.ros2.bag`: a run as a ROS 2 bag (MCAP, ``ros2msg`` schemas, CDR).

Importing this package imports neither ``rclpy`` nor any ROS message package;
:mod:`~encircle.runtime.ros2.agent` and :mod:`~encircle.runtime.ros2.world` do
(install the ``ros2`` extra). See
``docs/ros2.md``.
"""
