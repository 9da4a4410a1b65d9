from stereogrid.v1 import geometry_pb2 as _geometry_pb2
from stereogrid.v1 import header_pb2 as _header_pb2
from stereogrid.v1 import image_pb2 as _image_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class StereoFrame(_message.Message):
    __slots__ = ("header", "left", "right", "t_world_rig", "rig_id", "calibration_id", "t_world_rig_truth", "frame_index")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    LEFT_FIELD_NUMBER: _ClassVar[int]
    RIGHT_FIELD_NUMBER: _ClassVar[int]
    T_WORLD_RIG_FIELD_NUMBER: _ClassVar[int]
    RIG_ID_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_ID_FIELD_NUMBER: _ClassVar[int]
    T_WORLD_RIG_TRUTH_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    left: _image_pb2.Image
    right: _image_pb2.Image
    t_world_rig: _geometry_pb2.Transform
    rig_id: str
    calibration_id: str
    t_world_rig_truth: _geometry_pb2.Transform
    frame_index: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., left: _Optional[_Union[_image_pb2.Image, _Mapping]] = ..., right: _Optional[_Union[_image_pb2.Image, _Mapping]] = ..., t_world_rig: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., rig_id: _Optional[str] = ..., calibration_id: _Optional[str] = ..., t_world_rig_truth: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., frame_index: _Optional[int] = ...) -> None: ...
