from stereogrid.v1 import geometry_pb2 as _geometry_pb2
from stereogrid.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class PoseEstimate(_message.Message):
    __slots__ = ("header", "prior", "estimate", "score", "covariance", "converged", "map_id", "frame_index")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PRIOR_FIELD_NUMBER: _ClassVar[int]
    ESTIMATE_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    COVARIANCE_FIELD_NUMBER: _ClassVar[int]
    CONVERGED_FIELD_NUMBER: _ClassVar[int]
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    prior: _geometry_pb2.Transform
    estimate: _geometry_pb2.Transform
    score: float
    covariance: _containers.RepeatedScalarFieldContainer[float]
    converged: bool
    map_id: str
    frame_index: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., prior: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., estimate: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., score: _Optional[float] = ..., covariance: _Optional[_Iterable[float]] = ..., converged: _Optional[bool] = ..., map_id: _Optional[str] = ..., frame_index: _Optional[int] = ...) -> None: ...

class RelocalizeRequest(_message.Message):
    __slots__ = ("header", "prior", "window_m", "window_deg")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PRIOR_FIELD_NUMBER: _ClassVar[int]
    WINDOW_M_FIELD_NUMBER: _ClassVar[int]
    WINDOW_DEG_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    prior: _geometry_pb2.Transform
    window_m: float
    window_deg: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., prior: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., window_m: _Optional[float] = ..., window_deg: _Optional[float] = ...) -> None: ...
