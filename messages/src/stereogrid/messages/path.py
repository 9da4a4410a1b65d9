"""Path (the planner's 2D paths of lines and arcs) ⇄ protobuf, validated."""

from __future__ import annotations

import math

from stereogrid.geometry.path2d import Arc, Line, Path
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import geometry_pb2, planner_pb2


def pose2_to_msg(p) -> geometry_pb2.Pose2:
    return geometry_pb2.Pose2(x=float(p[0]), y=float(p[1]), yaw=float(p[2]))


def msg_to_pose2(msg: geometry_pb2.Pose2, *, name: str = "pose") -> tuple[float, float, float]:
    p = (msg.x, msg.y, msg.yaw)
    if not all(math.isfinite(v) for v in p):
        raise MessageError(f"{name}: holds NaN or infinite values")
    return p


def path_to_msg(path: Path) -> planner_pb2.Path:
    msg = planner_pb2.Path(start=pose2_to_msg(path.start))
    for s in path.segments:
        if isinstance(s, Line):
            msg.segments.add(line=planner_pb2.LineSegment(end=pose2_to_msg(s.end)))
        else:
            msg.segments.add(arc=planner_pb2.ArcSegment(length_m=s.length_m, turn_rad=s.turn_rad))
    return msg


def msg_to_path(msg: planner_pb2.Path) -> Path:
    """The Path of a message; MessageError names the bad segment."""
    start = msg_to_pose2(msg.start, name="path start")
    segs = []
    for n, s in enumerate(msg.segments):
        kind = s.WhichOneof("kind")
        if kind == "line":
            segs.append(Line(msg_to_pose2(s.line.end, name=f"path segment {n} end")))
        elif kind == "arc":
            if not (math.isfinite(s.arc.length_m) and math.isfinite(s.arc.turn_rad)):
                raise MessageError(f"path segment {n}: arc holds NaN or infinite values")
            segs.append(Arc(s.arc.length_m, s.arc.turn_rad))
        else:
            raise MessageError(f"path segment {n} is neither a line nor an arc")
    path = Path(start, segs)
    try:
        path.validate()
    except ValueError as exc:
        raise MessageError(f"path: {exc}") from None
    return path
