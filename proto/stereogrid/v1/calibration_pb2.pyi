from stereogrid.v1 import geometry_pb2 as _geometry_pb2
from stereogrid.v1 import header_pb2 as _header_pb2
from stereogrid.v1 import image_pb2 as _image_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class FlatfishRadial(_message.Message):
    __slots__ = ("axis_x_px", "axis_y_px", "aspect", "coefficients", "roll_rad")
    AXIS_X_PX_FIELD_NUMBER: _ClassVar[int]
    AXIS_Y_PX_FIELD_NUMBER: _ClassVar[int]
    ASPECT_FIELD_NUMBER: _ClassVar[int]
    COEFFICIENTS_FIELD_NUMBER: _ClassVar[int]
    ROLL_RAD_FIELD_NUMBER: _ClassVar[int]
    axis_x_px: float
    axis_y_px: float
    aspect: float
    coefficients: _containers.RepeatedScalarFieldContainer[float]
    roll_rad: float
    def __init__(self, axis_x_px: _Optional[float] = ..., axis_y_px: _Optional[float] = ..., aspect: _Optional[float] = ..., coefficients: _Optional[_Iterable[float]] = ..., roll_rad: _Optional[float] = ...) -> None: ...

class RadialTangential(_message.Message):
    __slots__ = ("coefficients",)
    COEFFICIENTS_FIELD_NUMBER: _ClassVar[int]
    coefficients: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, coefficients: _Optional[_Iterable[float]] = ...) -> None: ...

class KannalaBrandt(_message.Message):
    __slots__ = ("k1", "k2", "k3", "k4")
    K1_FIELD_NUMBER: _ClassVar[int]
    K2_FIELD_NUMBER: _ClassVar[int]
    K3_FIELD_NUMBER: _ClassVar[int]
    K4_FIELD_NUMBER: _ClassVar[int]
    k1: float
    k2: float
    k3: float
    k4: float
    def __init__(self, k1: _Optional[float] = ..., k2: _Optional[float] = ..., k3: _Optional[float] = ..., k4: _Optional[float] = ...) -> None: ...

class OmnidirectionalPolynomial(_message.Message):
    __slots__ = ("world_to_image", "image_to_world", "center_x_px", "center_y_px", "c", "d", "e")
    WORLD_TO_IMAGE_FIELD_NUMBER: _ClassVar[int]
    IMAGE_TO_WORLD_FIELD_NUMBER: _ClassVar[int]
    CENTER_X_PX_FIELD_NUMBER: _ClassVar[int]
    CENTER_Y_PX_FIELD_NUMBER: _ClassVar[int]
    C_FIELD_NUMBER: _ClassVar[int]
    D_FIELD_NUMBER: _ClassVar[int]
    E_FIELD_NUMBER: _ClassVar[int]
    world_to_image: _containers.RepeatedScalarFieldContainer[float]
    image_to_world: _containers.RepeatedScalarFieldContainer[float]
    center_x_px: float
    center_y_px: float
    c: float
    d: float
    e: float
    def __init__(self, world_to_image: _Optional[_Iterable[float]] = ..., image_to_world: _Optional[_Iterable[float]] = ..., center_x_px: _Optional[float] = ..., center_y_px: _Optional[float] = ..., c: _Optional[float] = ..., d: _Optional[float] = ..., e: _Optional[float] = ...) -> None: ...

class CameraModel(_message.Message):
    __slots__ = ("width", "height", "fx", "fy", "cx", "cy", "skew", "flatfish", "radial_tangential", "kannala_brandt", "omnidirectional", "max_angle_rad")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    SKEW_FIELD_NUMBER: _ClassVar[int]
    FLATFISH_FIELD_NUMBER: _ClassVar[int]
    RADIAL_TANGENTIAL_FIELD_NUMBER: _ClassVar[int]
    KANNALA_BRANDT_FIELD_NUMBER: _ClassVar[int]
    OMNIDIRECTIONAL_FIELD_NUMBER: _ClassVar[int]
    MAX_ANGLE_RAD_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    skew: float
    flatfish: FlatfishRadial
    radial_tangential: RadialTangential
    kannala_brandt: KannalaBrandt
    omnidirectional: OmnidirectionalPolynomial
    max_angle_rad: float
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., skew: _Optional[float] = ..., flatfish: _Optional[_Union[FlatfishRadial, _Mapping]] = ..., radial_tangential: _Optional[_Union[RadialTangential, _Mapping]] = ..., kannala_brandt: _Optional[_Union[KannalaBrandt, _Mapping]] = ..., omnidirectional: _Optional[_Union[OmnidirectionalPolynomial, _Mapping]] = ..., max_angle_rad: _Optional[float] = ...) -> None: ...

class RectifiedGeometry(_message.Message):
    __slots__ = ("width", "height", "fx", "fy", "cx", "cy", "hfov_deg", "r_rectleft_left", "r_rectright_right")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    HFOV_DEG_FIELD_NUMBER: _ClassVar[int]
    R_RECTLEFT_LEFT_FIELD_NUMBER: _ClassVar[int]
    R_RECTRIGHT_RIGHT_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    hfov_deg: float
    r_rectleft_left: _geometry_pb2.Quaternion
    r_rectright_right: _geometry_pb2.Quaternion
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., hfov_deg: _Optional[float] = ..., r_rectleft_left: _Optional[_Union[_geometry_pb2.Quaternion, _Mapping]] = ..., r_rectright_right: _Optional[_Union[_geometry_pb2.Quaternion, _Mapping]] = ...) -> None: ...

class StereoCalibration(_message.Message):
    __slots__ = ("header", "calibration_id", "rig_id", "left", "right", "t_left_right", "t_rig_left", "rectified", "baseline_m", "vertical_shift_px", "method")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_ID_FIELD_NUMBER: _ClassVar[int]
    RIG_ID_FIELD_NUMBER: _ClassVar[int]
    LEFT_FIELD_NUMBER: _ClassVar[int]
    RIGHT_FIELD_NUMBER: _ClassVar[int]
    T_LEFT_RIGHT_FIELD_NUMBER: _ClassVar[int]
    T_RIG_LEFT_FIELD_NUMBER: _ClassVar[int]
    RECTIFIED_FIELD_NUMBER: _ClassVar[int]
    BASELINE_M_FIELD_NUMBER: _ClassVar[int]
    VERTICAL_SHIFT_PX_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    calibration_id: str
    rig_id: str
    left: CameraModel
    right: CameraModel
    t_left_right: _geometry_pb2.Transform
    t_rig_left: _geometry_pb2.Transform
    rectified: RectifiedGeometry
    baseline_m: float
    vertical_shift_px: float
    method: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., calibration_id: _Optional[str] = ..., rig_id: _Optional[str] = ..., left: _Optional[_Union[CameraModel, _Mapping]] = ..., right: _Optional[_Union[CameraModel, _Mapping]] = ..., t_left_right: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., t_rig_left: _Optional[_Union[_geometry_pb2.Transform, _Mapping]] = ..., rectified: _Optional[_Union[RectifiedGeometry, _Mapping]] = ..., baseline_m: _Optional[float] = ..., vertical_shift_px: _Optional[float] = ..., method: _Optional[str] = ...) -> None: ...

class CalibrateRequest(_message.Message):
    __slots__ = ("header", "target_images", "target_kind", "target_distance_m", "aim_points", "rectified_hfov_deg", "rig_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TARGET_IMAGES_FIELD_NUMBER: _ClassVar[int]
    TARGET_KIND_FIELD_NUMBER: _ClassVar[int]
    TARGET_DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    AIM_POINTS_FIELD_NUMBER: _ClassVar[int]
    RECTIFIED_HFOV_DEG_FIELD_NUMBER: _ClassVar[int]
    RIG_ID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    target_images: _containers.RepeatedCompositeFieldContainer[_image_pb2.Image]
    target_kind: str
    target_distance_m: float
    aim_points: _containers.RepeatedScalarFieldContainer[float]
    rectified_hfov_deg: float
    rig_id: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., target_images: _Optional[_Iterable[_Union[_image_pb2.Image, _Mapping]]] = ..., target_kind: _Optional[str] = ..., target_distance_m: _Optional[float] = ..., aim_points: _Optional[_Iterable[float]] = ..., rectified_hfov_deg: _Optional[float] = ..., rig_id: _Optional[str] = ...) -> None: ...
