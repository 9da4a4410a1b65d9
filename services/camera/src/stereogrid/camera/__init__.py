"""stereogrid camera service: the synthetic office and lab with exact ground truth, real dataset
loaders, and the node that publishes StereoFrames.

    from stereogrid.camera import open_source
    src = open_source("sim:office", seed=0)
    src.rig, len(src), src[i], iter(src), src.scene.ground_truth_grid(origin, cell, dims)

A source's rig is a stereogrid.geometry StereoRig; its camera models, transforms and
rectification live in stereogrid.geometry too.
"""

from stereogrid.camera.datasets import FOLDER_FORMAT, read_pfm, write_folder, write_pfm
from stereogrid.camera.rig import GroundTruth, SourceError, StereoPair
from stereogrid.camera.scene import Scene, SceneBuilder
from stereogrid.camera.sim import SCENES, SimConfig, SimSource
from stereogrid.camera.sources import KINDS, open_source, shared_data_dir
from stereogrid.camera.targets import SpotTarget, render_spot_target, render_spot_target_pair

__all__ = [
    "FOLDER_FORMAT",
    "KINDS",
    "SCENES",
    "GroundTruth",
    "Scene",
    "SceneBuilder",
    "SimConfig",
    "SimSource",
    "SourceError",
    "SpotTarget",
    "StereoPair",
    "open_source",
    "read_pfm",
    "render_spot_target",
    "render_spot_target_pair",
    "shared_data_dir",
    "write_folder",
    "write_pfm",
]
