"""stereogrid calibrate service: flatfish spot-pattern calibration of (fish-eye) cameras, standard
targets through OpenCV, imports, and rectification maps. Pure core (numpy in, numpy out):

    from stereogrid.calibrate import flatfish, standard, imports, maps
    ff = flatfish.calibrate_camera(img, distance_m=2.0, spacing_m=0.1, hfov_deg=90, aim=(0, 0))
    cal, L, R = flatfish.calibrate_rig(left, right, distance_m=..., spacing_m=..., hfov_deg=...,
                                       aim_left=(0, 0), aim_right=(1.5, 0))
    cal = standard.calibrate_stereo_views(lefts, rights, standard.Target("chessboard", 9, 6, 1.0))
    cal = imports.import_asl("cam0_sensor.yaml", "cam1_sensor.yaml", hfov_deg=100)
    left_r, right_r = maps.rectification_maps(cal).remap(left, right)
    calibration.save(cal, "rig.yaml"); calibration.load("rig.yaml")
"""

from stereogrid.calibrate.calibration import Calibration, load, rig_from_cameras, save
from stereogrid.calibrate.errors import CalibrationError
from stereogrid.calibrate.flatfish import (
    FlatfishCamera,
    FlatfishParams,
    calibrate_camera,
    calibrate_rig,
)
from stereogrid.calibrate.maps import RectificationMaps, kept_hfov_deg, rectification_maps, rectify
from stereogrid.calibrate.spots import SpotParams, catalogue, spotness

__all__ = [
    "Calibration",
    "CalibrationError",
    "FlatfishCamera",
    "FlatfishParams",
    "RectificationMaps",
    "SpotParams",
    "calibrate_camera",
    "calibrate_rig",
    "catalogue",
    "kept_hfov_deg",
    "load",
    "rectification_maps",
    "rectify",
    "rig_from_cameras",
    "save",
    "spotness",
]
