"""stereogrid.geometry: one definition of each geometric thing every service shares (camera models,
stereo rigs, rigid transforms, rectification). Pure numpy, scipy and OpenCV; no zenoh, rerun or
protobuf.

    from stereogrid.geometry import fisheye, raw_rig, rectify_maps, transform
    lens = fisheye(640, 480, 100.0)                        # a CameraModel
    rig = raw_rig(lens, lens, transform(t=(0.12, 0, 0)), hfov_deg=80.0)   # a StereoRig
    lx, ly, rx, ry = rectify_maps(rig)                     # rectified pixel -> raw pixel
"""

from stereogrid.geometry import transforms
from stereogrid.geometry.camera import MODELS, CameraModel, fisheye, model_name, pinhole
from stereogrid.geometry.grid_spec import GridSpec as GridSpec
from stereogrid.geometry.rig import StereoRig, back_project
from stereogrid.geometry.transforms import (
    R_RIG_CAM,
    camera_in_rig,
    check_rigid,
    invert,
    is_rigid,
    orthonormalize,
    quaternion_to_rotation,
    rig_pose,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
    rotation_from_vector,
    rotation_to_quaternion,
    rotation_vector,
    transform,
    yaw_of,
)

# rectification needs OpenCV: its names load on first use, so that what imports geometry for
# a GridSpec or a transform (the message layer, the core commands) does not load cv2
_RECTIFY = ("raw_rig", "rectify_maps", "rig_from_rectification", "stereo_rectification")


def __getattr__(name: str):
    if name in _RECTIFY:
        from stereogrid.geometry import rectify

        return getattr(rectify, name)
    raise AttributeError(f"module 'stereogrid.geometry' has no attribute {name!r}")


__all__ = [
    "MODELS",
    "R_RIG_CAM",
    "CameraModel",
    "StereoRig",
    "back_project",
    "camera_in_rig",
    "check_rigid",
    "fisheye",
    "invert",
    "is_rigid",
    "model_name",
    "orthonormalize",
    "pinhole",
    "quaternion_to_rotation",
    "raw_rig",
    "rectify_maps",
    "rig_from_rectification",
    "rig_pose",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_angle",
    "rotation_from_vector",
    "rotation_to_quaternion",
    "rotation_vector",
    "stereo_rectification",
    "transform",
    "transforms",
    "yaw_of",
]
