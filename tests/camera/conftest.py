from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stereogrid.camera import shared_data_dir
from stereogrid.stereo import Rectifier


@pytest.fixture(scope="session")
def data_dir() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.fail(
            f"the shared data folder {d} is missing (set SG_DATA or put it at ../shared/data)"
        )
    return d


def rectified_u8(rig, pair) -> tuple[np.ndarray, np.ndarray]:
    """The pair through the one rectifier (the stereo service's), as uint8 (0 where a rectified
    pixel has no source) for OpenCV's feature matchers."""
    left, right = Rectifier.from_rig(rig).rectify(pair.left, pair.right)
    return tuple(
        np.clip(np.nan_to_num(im), 0, 255).round().astype(np.uint8) for im in (left, right)
    )
