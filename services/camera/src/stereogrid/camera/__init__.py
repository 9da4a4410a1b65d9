"""stereogrid camera service: the synthetic office and lab with exact ground truth, real dataset
loaders, and the node that publishes StereoFrames.

    from stereogrid.camera import open_source
    src = open_source("sim:office", seed=0)
    src.rig, len(src), src[i], iter(src), src.scene.ground_truth_grid(origin, cell, dims)
"""

from stereogrid.camera.datasets import FOLDER_FORMAT, read_pfm, write_folder, write_pfm
from stereogrid.camera.geometry import R_RIG_CAM, camera_in_rig, invert, rig_pose
from stereogrid.camera.lens import CameraModel, fisheye, pinhole
from stereogrid.camera.rectify import rectify_maps, rectify_pair, stereo_rectification
from stereogrid.camera.rig import GroundTruth, SourceError, StereoPair, StereoRig
from stereogrid.camera.scene import Scene, SceneBuilder
from stereogrid.camera.sim import SCENES, SimConfig, SimSource
from stereogrid.camera.sources import KINDS, open_source, shared_data_dir
from stereogrid.camera.targets import SpotTarget, render_spot_target, render_spot_target_pair

__all__ = [
    "FOLDER_FORMAT",
    "KINDS",
    "R_RIG_CAM",
    "SCENES",
    "CameraModel",
    "GroundTruth",
    "Scene",
    "SceneBuilder",
    "SimConfig",
    "SimSource",
    "SourceError",
    "SpotTarget",
    "StereoPair",
    "StereoRig",
    "camera_in_rig",
    "fisheye",
    "invert",
    "open_source",
    "pinhole",
    "read_pfm",
    "rectify_maps",
    "rectify_pair",
    "render_spot_target",
    "render_spot_target_pair",
    "rig_pose",
    "shared_data_dir",
    "stereo_rectification",
    "write_folder",
    "write_pfm",
]
