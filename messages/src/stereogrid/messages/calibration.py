"""StereoCalibration ⇄ stereogrid.geometry.StereoRig, validated.

The message carries the rig's rectified pinhole geometry and both raw camera models. A rectified
rig (its images need no remap) goes out with ideal pinhole models whose right one carries the
residual vertical shift in its cy; such a pair decodes back to a rectified rig, so the shift is
applied once, by the rectifier. Any other pair (a distortion model, a rectifying rotation, other
intrinsics) decodes to a raw rig.

Fields a sender may leave out: t_rig_left (identity: the rig frame is the rectified-left camera),
t_left_right (it follows from the rectifying rotations and the baseline) and the rectifying
rotations (identity). An unknown focal length or baseline goes out as 0 and comes back as NaN.
"""

from __future__ import annotations

import math

import numpy as np

from stereogrid.geometry import CameraModel, StereoRig, rig_from_rectification
from stereogrid.geometry.transforms import quaternion_to_rotation, rotation_to_quaternion
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import calibration_pb2, geometry_pb2, header_pb2

# The decoded model's field of view when the message gives none (max_angle_rad 0).
KANNALA_BRANDT_MAX_ANGLE_RAD = math.radians(100.0)
MAX_VERTICAL_SHIFT_PX = 16.0

# Lens models the message has that stereogrid.geometry has no model for.
_UNSUPPORTED = ("omnidirectional",)


def camera_model_to_msg(m: CameraModel) -> calibration_pb2.CameraModel:
    """One camera model (any of geometry.MODELS) as a CameraModel message."""
    msg = calibration_pb2.CameraModel(
        width=m.width,
        height=m.height,
        fx=m.fx,
        fy=m.fy,
        cx=m.cx,
        cy=m.cy,
        skew=m.skew,
        max_angle_rad=m.max_angle_rad,
    )
    if m.model == "radtan":
        msg.radial_tangential.coefficients.extend(m.params)
    elif m.model == "equidistant":
        k1, k2, k3, k4 = m.params
        msg.kannala_brandt.CopyFrom(calibration_pb2.KannalaBrandt(k1=k1, k2=k2, k3=k3, k4=k4))
    elif m.model == "flatfish":
        msg.flatfish.CopyFrom(
            calibration_pb2.FlatfishRadial(
                axis_x_px=m.cx,
                axis_y_px=m.cy,
                aspect=m.fy / m.fx,
                coefficients=list(m.params),
                roll_rad=m.roll,
            )
        )
    return msg


def msg_to_camera_model(msg: calibration_pb2.CameraModel, *, name: str = "camera") -> CameraModel:
    """The CameraModel of a message; MessageError names the camera and what is wrong."""
    kind = msg.WhichOneof("distortion")
    if kind in _UNSUPPORTED:
        raise MessageError(f"{name}: camera model with {kind} distortion is not supported here")
    common = dict(
        width=int(msg.width),
        height=int(msg.height),
        fx=msg.fx,
        fy=msg.fy,
        cx=msg.cx,
        cy=msg.cy,
        skew=msg.skew,
    )
    if msg.max_angle_rad:
        common["max_angle_rad"] = msg.max_angle_rad
    try:
        if kind == "radial_tangential":
            return CameraModel(
                **common, model="radtan", params=tuple(msg.radial_tangential.coefficients)
            )
        if kind == "kannala_brandt":
            k = msg.kannala_brandt
            common.setdefault("max_angle_rad", KANNALA_BRANDT_MAX_ANGLE_RAD)
            return CameraModel(**common, model="equidistant", params=(k.k1, k.k2, k.k3, k.k4))
        if kind == "flatfish":
            f = msg.flatfish
            return CameraModel(
                **common, model="flatfish", params=tuple(f.coefficients), roll=f.roll_rad
            )
        return CameraModel(**common)
    except ValueError as exc:
        raise MessageError(f"{name}: {exc}") from None


def _quaternion(R: np.ndarray) -> geometry_pb2.Quaternion:
    w, x, y, z = rotation_to_quaternion(R)
    return geometry_pb2.Quaternion(w=w, x=x, y=y, z=z)


def _rotation(q: geometry_pb2.Quaternion, name: str) -> np.ndarray:
    """The rotation of a quaternion field; an unset one (all zero) is the identity."""
    v = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        return np.eye(3)
    if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:
        raise MessageError(f"calibration: {name} has norm {norm:.6f}, expected 1")
    return quaternion_to_rotation(v / norm)


def calibration_to_msg(
    rig: StereoRig, *, header: header_pb2.Header | None = None, method: str = ""
) -> calibration_pb2.StereoCalibration:
    """The rig as a StereoCalibration (its rectified geometry, its raw models when raw). method
    names where the calibration came from (default: the rig's own, else "import")."""
    msg = calibration_pb2.StereoCalibration(
        calibration_id=rig.calibration_id,
        rig_id=rig.rig_id,
        baseline_m=rig.baseline_m if math.isfinite(rig.baseline_m) else 0.0,
        vertical_shift_px=rig.vertical_shift_px,
        method=method or rig.method or "import",
    )
    if header is not None:
        msg.header.CopyFrom(header)
    fx = rig.fx if math.isfinite(rig.fx) else 0.0
    fy = rig.fy if math.isfinite(rig.fy) else 0.0
    msg.rectified.CopyFrom(
        calibration_pb2.RectifiedGeometry(
            width=rig.width,
            height=rig.height,
            fx=fx,
            fy=fy,
            cx=rig.cx,
            cy=rig.cy,
            hfov_deg=rig.hfov_deg if math.isfinite(rig.fx) else 0.0,
        )
    )
    msg.t_rig_left.CopyFrom(codec.matrix_to_transform(rig.T_rig_left))
    if rig.rectified:
        cam = calibration_pb2.CameraModel(
            width=rig.width, height=rig.height, fx=fx, fy=fy, cx=rig.cx, cy=rig.cy
        )
        msg.left.CopyFrom(cam)
        cam.cy = rig.cy + rig.vertical_shift_px
        msg.right.CopyFrom(cam)
        T_lr = np.eye(4)
        T_lr[0, 3] = msg.baseline_m
        msg.t_left_right.CopyFrom(codec.matrix_to_transform(T_lr))
        msg.rectified.r_rectleft_left.CopyFrom(_quaternion(np.eye(3)))
        msg.rectified.r_rectright_right.CopyFrom(_quaternion(np.eye(3)))
    else:
        msg.left.CopyFrom(camera_model_to_msg(rig.left_model))
        msg.right.CopyFrom(camera_model_to_msg(rig.right_model))
        msg.t_left_right.CopyFrom(codec.matrix_to_transform(rig.T_left_right))
        msg.rectified.r_rectleft_left.CopyFrom(_quaternion(rig.R_rect_left))
        msg.rectified.r_rectright_right.CopyFrom(_quaternion(rig.R_rect_right))
    return msg


def msg_to_calibration(msg: calibration_pb2.StereoCalibration) -> StereoRig:
    """The StereoRig of a StereoCalibration; MessageError says what is wrong."""
    r = msg.rectified
    if r.width == 0 or r.height == 0:
        raise MessageError("calibration: rectified geometry is missing (width or height is 0)")
    shift = msg.vertical_shift_px
    if not math.isfinite(shift) or abs(shift) > MAX_VERTICAL_SHIFT_PX:
        raise MessageError(
            f"calibration: vertical_shift_px {shift} is outside ±{MAX_VERTICAL_SHIFT_PX:g} rows"
        )
    nan = float("nan")
    # checked even where a rectified rig does not need it: a field sent broken is refused
    T_left_right = (
        codec.transform_to_matrix(msg.t_left_right, name="calibration: t_left_right")
        if msg.HasField("t_left_right")
        else None
    )
    T_rig_left = (
        codec.transform_to_matrix(msg.t_rig_left, name="calibration: t_rig_left")
        if msg.HasField("t_rig_left")
        else np.eye(4)
    )
    try:
        rectified = StereoRig(
            width=int(r.width),
            height=int(r.height),
            fx=r.fx or nan,
            fy=r.fy or nan,
            cx=r.cx,
            cy=r.cy,
            baseline_m=msg.baseline_m or nan,
            T_rig_left=T_rig_left,
            vertical_shift_px=shift,
            rig_id=msg.rig_id,
            calibration_id=msg.calibration_id,
            method=msg.method,
        )
    except ValueError as exc:
        raise MessageError(f"calibration: {exc}") from None
    if not (msg.left.width and msg.right.width):
        return rectified  # no raw models: the images are the rectified ones
    undistorted = msg.left.WhichOneof("distortion") is msg.right.WhichOneof("distortion") is None
    if not r.fx and undistorted:
        return rectified  # an uncalibrated source (no focal length): its images as they are
    left = msg_to_camera_model(msg.left, name="calibration: left camera")
    right = msg_to_camera_model(msg.right, name="calibration: right camera")
    R_left = _rotation(r.r_rectleft_left, "r_rectleft_left")
    R_right = _rotation(r.r_rectright_right, "r_rectright_right")
    if not (r.fx > 0 and r.fy > 0):
        raise MessageError("calibration: a raw rig needs its rectified focal lengths")
    rect = CameraModel(int(r.width), int(r.height), r.fx, r.fy, r.cx, r.cy)
    if _ideal(left, R_left, rect, (0.0,)) and _ideal(right, R_right, rect, (0.0, shift)):
        return rectified
    try:
        return rig_from_rectification(
            left,
            right,
            R_left,
            R_right,
            rect,
            rectified.baseline_m,
            rig_id=msg.rig_id,
            method=msg.method,
            T_left_right=T_left_right,
            T_rig_left=T_rig_left,
            vertical_shift_px=shift,
            calibration_id=msg.calibration_id,
        )
    except ValueError as exc:
        raise MessageError(f"calibration: {exc}") from None


def _ideal(model: CameraModel, R: np.ndarray, rect: CameraModel, cy_offsets) -> bool:
    """True for a camera that images the rectified view itself: an undistorted pinhole of the
    rectified intrinsics (cy moved by one of cy_offsets) that the rectification does not turn."""
    return (
        model.model == "pinhole"
        and model.skew == 0.0
        and (model.width, model.height) == (rect.width, rect.height)
        and np.allclose((model.fx, model.fy, model.cx), (rect.fx, rect.fy, rect.cx))
        and any(abs(model.cy - (rect.cy + d)) < 1e-6 for d in cy_offsets)
        and np.allclose(R, np.eye(3), atol=1e-9)
    )
