r"""A run as an MCAP file (``run.mcap``) with Foxglove's well-known schemas.

Channels (log time = the run's time in ns from 0):

``/vehicle_{i}/pose``
    ``foxglove.PoseInFrame`` (protobuf) in frame ``world``: vehicle i's position
    :math:`(x_i, y_i, 0)` and heading :math:`\theta_i` (4) as a rotation about z.
``/target/pose``
    ``foxglove.PoseInFrame``: the target :math:`(x_{obj}, y_{obj}, \theta_{obj})`.
``/scene``
    ``foxglove.SceneUpdate``: entity ``team`` with an arrow per vehicle (its pose),
    a sphere per virtual point :math:`r_{vv,i}` (6), the circle of radius
    :math:`\xi` about the virtual target (12) as a line loop and the target as
    a sphere.
``/trails``
    ``foxglove.SceneUpdate``: entity ``trails``, one line strip per vehicle
    (:class:`~encircle.logs.frames.Trails`), written when the trails gain a point.
``/vehicle_{i}/errors``
    JSON with a JSON schema: ``{"radius": C1 [m], "spacing": C2 [rad],
    "heading": C3 [rad]}`` plus, on a leader with the filter on,
    ``"estimate_x"``, ``"estimate_y"`` (34), m: fields Foxglove's Plot panel
    draws (``/vehicle_1/errors.radius``).

Every number is written as a double: poses read back equal the result's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .frames import Frame, Trails, trail_spacing

if TYPE_CHECKING:
    from ..scenario import Scenario

__all__ = ["ERRORS_SCHEMA", "FRAME_ID", "McapLog"]

#: The frame every pose is given in.
FRAME_ID = "world"
#: JSON schema of the errors channels.
ERRORS_SCHEMA: dict[str, Any] = {
    "title": "encircle.Errors",
    "type": "object",
    "properties": {
        "radius": {"type": "number", "description": "C1 error, m"},
        "spacing": {"type": "number", "description": "C2 error, rad"},
        "heading": {"type": "number", "description": "C3 error, rad"},
        "estimate_x": {"type": "number", "description": "filter estimate x, m"},
        "estimate_y": {"type": "number", "description": "filter estimate y, m"},
    },
    "required": ["radius", "spacing", "heading"],
}
_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)


class McapLog:
    """Write frames to the MCAP file ``path`` (see the module docstring).

    Parameters
    ----------
    path : str or pathlib.Path
    scenario : Scenario
    samples : int
        Number of frames expected (sets the trail spacing).
    """

    def __init__(self, path: str | Path, scenario: Scenario, samples: int) -> None:
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from mcap.writer import CompressionType, Writer
        from mcap_protobuf.schema import register_schema

        self.n = n = scenario.vehicles.count
        self.xi = float(scenario.formation.radius)
        self.leaders = (
            set(i - 1 for i in scenario.network.leaders) if scenario.filter.enabled else set()
        )
        self.trails = Trails(trail_spacing(samples))
        self._file = open(path, "wb")  # closed in close()
        w = self.writer = Writer(self._file, compression=CompressionType.ZSTD)
        w.start(profile="", library="encircle")
        pose_schema = register_schema(w, PoseInFrame)
        scene_schema = register_schema(w, SceneUpdate)
        errors_schema = w.register_schema(
            name="encircle.Errors",
            encoding="jsonschema",
            data=json.dumps(ERRORS_SCHEMA).encode(),
        )

        def channel(topic: str, schema: int, encoding: str) -> int:
            return w.register_channel(topic=topic, message_encoding=encoding, schema_id=schema)

        self.pose = [channel(f"/vehicle_{i + 1}/pose", pose_schema, "protobuf") for i in range(n)]
        self.errors = [channel(f"/vehicle_{i + 1}/errors", errors_schema, "json") for i in range(n)]
        self.target = channel("/target/pose", pose_schema, "protobuf")
        self.scene = channel("/scene", scene_schema, "protobuf")
        self.trail_channel = channel("/trails", scene_schema, "protobuf")

    def _add(self, channel: int, t_ns: int, data: bytes) -> None:
        self.writer.add_message(channel_id=channel, log_time=t_ns, publish_time=t_ns, data=data)

    def write(self, frame: Frame) -> None:
        """Write one frame at its time."""
        from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.Point3_pb2 import Point3
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
        from google.protobuf.timestamp_pb2 import Timestamp

        t_ns = round(frame.t * 1e9)
        stamp = Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)
        grey = Color(r=0.5, g=0.5, b=0.5, a=1.0)
        arrows, spheres, lines, strips = [], [], [], []
        trails = self.trails.update(frame.point)
        for i in range(self.n):
            x, y, th = (float(v) for v in frame.pose[i])
            p = _pose(x, y, th)
            self._add(
                self.pose[i],
                t_ns,
                PoseInFrame(timestamp=stamp, frame_id=FRAME_ID, pose=p).SerializeToString(),
            )
            body: dict[str, float] = dict(
                zip(
                    ("radius", "spacing", "heading"),
                    (float(v) for v in frame.errors[:, i]),
                    strict=True,
                )
            )
            if i in self.leaders and np.isfinite(frame.estimate[i]).all():
                body["estimate_x"], body["estimate_y"] = (float(v) for v in frame.estimate[i])
            # A non-finite error (a vehicle on the virtual target) is written as JSON's null.
            clean = {k: (v if math.isfinite(v) else None) for k, v in body.items()}
            self._add(self.errors[i], t_ns, json.dumps(clean).encode())
            colour = (
                Color(r=0.12, g=0.47, b=0.71, a=1.0)
                if i not in self.leaders
                else Color(r=0.0, g=0.0, b=0.0, a=1.0)
            )
            arrows.append(
                ArrowPrimitive(
                    pose=p,
                    shaft_length=0.2 * self.xi,
                    shaft_diameter=0.03 * self.xi,
                    head_length=0.1 * self.xi,
                    head_diameter=0.08 * self.xi,
                    color=colour,
                )
            )
            px, py = (float(v) for v in frame.point[i])
            spheres.append(
                SpherePrimitive(
                    pose=_pose(px, py, 0.0),
                    size=Vector3(x=0.06 * self.xi, y=0.06 * self.xi, z=0.06 * self.xi),
                    color=colour,
                )
            )
            if trails is not None:
                strips.append(
                    LinePrimitive(
                        type=LinePrimitive.LINE_STRIP,
                        pose=_pose(0.0, 0.0, 0.0),
                        thickness=0.01 * self.xi,
                        points=[Point3(x=float(a), y=float(b), z=0.0) for a, b in trails[i]],
                        color=colour,
                    )
                )
        cx, cy = (float(v) for v in frame.centre)
        circle = [
            Point3(x=cx + self.xi * math.cos(a), y=cy + self.xi * math.sin(a), z=0.0)
            for a in _CIRCLE
        ]
        lines.append(
            LinePrimitive(
                type=LinePrimitive.LINE_LOOP,
                pose=_pose(0.0, 0.0, 0.0),
                thickness=0.01 * self.xi,
                points=circle,
                color=grey,
            )
        )
        tx, ty, tth = (float(v) for v in frame.target)
        spheres.append(
            SpherePrimitive(
                pose=_pose(tx, ty, tth),
                size=Vector3(x=0.1 * self.xi, y=0.1 * self.xi, z=0.1 * self.xi),
                color=Color(r=0.8, g=0.1, b=0.1, a=1.0),
            )
        )
        self._add(
            self.target,
            t_ns,
            PoseInFrame(
                timestamp=stamp, frame_id=FRAME_ID, pose=_pose(tx, ty, tth)
            ).SerializeToString(),
        )
        entity = SceneEntity(
            timestamp=stamp,
            frame_id=FRAME_ID,
            id="team",
            arrows=arrows,
            spheres=spheres,
            lines=lines,
        )
        self._add(self.scene, t_ns, SceneUpdate(entities=[entity]).SerializeToString())
        if strips:
            entity = SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id="trails", lines=strips)
            self._add(self.trail_channel, t_ns, SceneUpdate(entities=[entity]).SerializeToString())

    def close(self) -> None:
        """Write the summary and close the file."""
        self.writer.finish()
        self._file.close()


def _pose(x: float, y: float, theta: float) -> Any:
    """A foxglove.Pose at (x, y, 0) turned by ``theta`` about z (quaternion of theta/2)."""
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    half = 0.5 * theta
    return Pose(
        position=Vector3(x=x, y=y, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)),
    )
