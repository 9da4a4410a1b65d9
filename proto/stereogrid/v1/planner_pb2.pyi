from stereogrid.v1 import geometry_pb2 as _geometry_pb2
from stereogrid.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class LineSegment(_message.Message):
    __slots__ = ("end",)
    END_FIELD_NUMBER: _ClassVar[int]
    end: _geometry_pb2.Pose2
    def __init__(self, end: _Optional[_Union[_geometry_pb2.Pose2, _Mapping]] = ...) -> None: ...

class ArcSegment(_message.Message):
    __slots__ = ("length_m", "turn_rad")
    LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    TURN_RAD_FIELD_NUMBER: _ClassVar[int]
    length_m: float
    turn_rad: float
    def __init__(self, length_m: _Optional[float] = ..., turn_rad: _Optional[float] = ...) -> None: ...

class PathSegment(_message.Message):
    __slots__ = ("line", "arc")
    LINE_FIELD_NUMBER: _ClassVar[int]
    ARC_FIELD_NUMBER: _ClassVar[int]
    line: LineSegment
    arc: ArcSegment
    def __init__(self, line: _Optional[_Union[LineSegment, _Mapping]] = ..., arc: _Optional[_Union[ArcSegment, _Mapping]] = ...) -> None: ...

class Path(_message.Message):
    __slots__ = ("start", "segments")
    START_FIELD_NUMBER: _ClassVar[int]
    SEGMENTS_FIELD_NUMBER: _ClassVar[int]
    start: _geometry_pb2.Pose2
    segments: _containers.RepeatedCompositeFieldContainer[PathSegment]
    def __init__(self, start: _Optional[_Union[_geometry_pb2.Pose2, _Mapping]] = ..., segments: _Optional[_Iterable[_Union[PathSegment, _Mapping]]] = ...) -> None: ...

class RobotBox(_message.Message):
    __slots__ = ("min_corner", "max_corner", "probability")
    MIN_CORNER_FIELD_NUMBER: _ClassVar[int]
    MAX_CORNER_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    min_corner: _geometry_pb2.Vector3
    max_corner: _geometry_pb2.Vector3
    probability: float
    def __init__(self, min_corner: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., max_corner: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., probability: _Optional[float] = ...) -> None: ...

class RobotCylinder(_message.Message):
    __slots__ = ("base_centre", "radius_m", "height_m", "probability")
    BASE_CENTRE_FIELD_NUMBER: _ClassVar[int]
    RADIUS_M_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_M_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    base_centre: _geometry_pb2.Vector3
    radius_m: float
    height_m: float
    probability: float
    def __init__(self, base_centre: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., radius_m: _Optional[float] = ..., height_m: _Optional[float] = ..., probability: _Optional[float] = ...) -> None: ...

class RobotModel(_message.Message):
    __slots__ = ("robot_id", "boxes", "cylinders")
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    BOXES_FIELD_NUMBER: _ClassVar[int]
    CYLINDERS_FIELD_NUMBER: _ClassVar[int]
    robot_id: str
    boxes: _containers.RepeatedCompositeFieldContainer[RobotBox]
    cylinders: _containers.RepeatedCompositeFieldContainer[RobotCylinder]
    def __init__(self, robot_id: _Optional[str] = ..., boxes: _Optional[_Iterable[_Union[RobotBox, _Mapping]]] = ..., cylinders: _Optional[_Iterable[_Union[RobotCylinder, _Mapping]]] = ...) -> None: ...

class PathQuery(_message.Message):
    __slots__ = ("header", "path", "robot", "threshold", "unknown_prior")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PATH_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_PRIOR_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    path: Path
    robot: RobotModel
    threshold: float
    unknown_prior: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., path: _Optional[_Union[Path, _Mapping]] = ..., robot: _Optional[_Union[RobotModel, _Mapping]] = ..., threshold: _Optional[float] = ..., unknown_prior: _Optional[float] = ...) -> None: ...

class PathCheck(_message.Message):
    __slots__ = ("header", "probabilities", "poses", "max_probability", "first_conflict_index", "collision_free")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PROBABILITIES_FIELD_NUMBER: _ClassVar[int]
    POSES_FIELD_NUMBER: _ClassVar[int]
    MAX_PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    FIRST_CONFLICT_INDEX_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FREE_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    probabilities: _containers.RepeatedScalarFieldContainer[float]
    poses: _containers.RepeatedCompositeFieldContainer[_geometry_pb2.Pose2]
    max_probability: float
    first_conflict_index: int
    collision_free: bool
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., probabilities: _Optional[_Iterable[float]] = ..., poses: _Optional[_Iterable[_Union[_geometry_pb2.Pose2, _Mapping]]] = ..., max_probability: _Optional[float] = ..., first_conflict_index: _Optional[int] = ..., collision_free: _Optional[bool] = ...) -> None: ...

class PlanRequest(_message.Message):
    __slots__ = ("header", "start", "goal", "robot", "threshold", "risk_weight", "unknown_prior", "timeout_s")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    GOAL_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    RISK_WEIGHT_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_PRIOR_FIELD_NUMBER: _ClassVar[int]
    TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    start: _geometry_pb2.Pose2
    goal: _geometry_pb2.Pose2
    robot: RobotModel
    threshold: float
    risk_weight: float
    unknown_prior: float
    timeout_s: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., start: _Optional[_Union[_geometry_pb2.Pose2, _Mapping]] = ..., goal: _Optional[_Union[_geometry_pb2.Pose2, _Mapping]] = ..., robot: _Optional[_Union[RobotModel, _Mapping]] = ..., threshold: _Optional[float] = ..., risk_weight: _Optional[float] = ..., unknown_prior: _Optional[float] = ..., timeout_s: _Optional[float] = ...) -> None: ...

class Plan(_message.Message):
    __slots__ = ("header", "found", "poses", "length_m", "max_probability", "expanded", "reason", "request")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    FOUND_FIELD_NUMBER: _ClassVar[int]
    POSES_FIELD_NUMBER: _ClassVar[int]
    LENGTH_M_FIELD_NUMBER: _ClassVar[int]
    MAX_PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    EXPANDED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    REQUEST_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    found: bool
    poses: _containers.RepeatedCompositeFieldContainer[_geometry_pb2.Pose2]
    length_m: float
    max_probability: float
    expanded: int
    reason: str
    request: PlanRequest
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., found: _Optional[bool] = ..., poses: _Optional[_Iterable[_Union[_geometry_pb2.Pose2, _Mapping]]] = ..., length_m: _Optional[float] = ..., max_probability: _Optional[float] = ..., expanded: _Optional[int] = ..., reason: _Optional[str] = ..., request: _Optional[_Union[PlanRequest, _Mapping]] = ...) -> None: ...
