from stereogrid.v1 import array_pb2 as _array_pb2
from stereogrid.v1 import geometry_pb2 as _geometry_pb2
from stereogrid.v1 import header_pb2 as _header_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class StereoEvidence(_message.Message):
    __slots__ = ("header", "rig_id", "t_world_rig", "left_origin", "right_origin", "feature_px", "disparity", "weight", "endpoint", "feature_id", "depth_bounds", "frame_index", "part", "parts", "frame_published_ns", "camera")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    RIG_ID_FIELD_NUMBER: _ClassVar[int]
    T_WORLD_RIG_FIELD_NUMBER: _ClassVar[int]
    LEFT_ORIGIN_FIELD_NUMBER: _ClassVar[int]
    RIGHT_ORIGIN_FIELD_NUMBER: _ClassVar[int]
    FEATURE_PX_FIELD_NUMBER: _ClassVar[int]
    DISPARITY_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    ENDPOINT_FIELD_NUMBER: _ClassVar[int]
    FEATURE_ID_FIELD_NUMBER: _ClassVar[int]
    DEPTH_BOUNDS_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    PART_FIELD_NUMBER: _ClassVar[int]
    PARTS_FIELD_NUMBER: _ClassVar[int]
    FRAME_PUBLISHED_NS_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    rig_id: str
    t_world_rig: _geometry_pb2.Transform
    left_origin: _geometry_pb2.Vector3
    right_origin: _geometry_pb2.Vector3
    feature_px: _array_pb2.NdArray
    disparity: _array_pb2.NdArray
    weight: _array_pb2.NdArray
    endpoint: _array_pb2.NdArray
    feature_id: _array_pb2.NdArray
    depth_bounds: _array_pb2.NdArray
    frame_index: int
    part: int
    parts: int
    frame_published_ns: int
    camera: EvidenceCamera
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., rig_id: _Optional[str] = ..., t_world_rig: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., left_origin: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., right_origin: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., feature_px: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., disparity: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., weight: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., endpoint: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., feature_id: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., depth_bounds: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., frame_index: _Optional[int] = ..., part: _Optional[int] = ..., parts: _Optional[int] = ..., frame_published_ns: _Optional[int] = ..., camera: _Optional[_Union[EvidenceCamera, _Mapping]] = ...) -> None: ...

class EvidenceCamera(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy", "t_world_left")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    T_WORLD_LEFT_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    t_world_left: _geometry_pb2.Transform
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., t_world_left: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ...) -> None: ...
