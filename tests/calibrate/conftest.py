"""Shared, session-scoped renders (a spot target costs seconds) and the real data folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from stereogrid.calibrate import flatfish
from stereogrid.camera import render_spot_target, render_spot_target_pair, shared_data_dir
from stereogrid.geometry import fisheye

AIM = (0.3, -0.2)
DISTANCE = 2.0


@pytest.fixture(scope="session")
def data_dir() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.fail(
            f"the shared data folder {d} is missing (set SG_DATA or put it at ../shared/data)"
        )
    return d


@pytest.fixture(scope="session")
def target90():
    cam = fisheye(640, 480, 90.0)
    return render_spot_target(cam, DISTANCE, roll_rad=0.02, aim=AIM, supersample=2, seed=3)


@pytest.fixture(scope="session")
def ff90(target90):
    img, truth = target90
    return flatfish.calibrate_camera(
        img, distance_m=DISTANCE, spacing_m=truth.spacing_m, hfov_deg=90.0, aim=AIM
    )


@pytest.fixture(scope="session")
def target120():
    cam = fisheye(640, 480, 120.0)
    return render_spot_target(
        cam, DISTANCE, roll_rad=-0.03, aim=(-0.4, 0.25), supersample=2, seed=4
    )


@pytest.fixture(scope="session")
def pair90():
    cam = fisheye(640, 480, 90.0)
    return render_spot_target_pair(
        cam, cam, 0.12, DISTANCE, roll_rad=0.015, aim=(0.2, 0.1), supersample=2, seed=5
    )
