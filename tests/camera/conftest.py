from __future__ import annotations

from pathlib import Path

import pytest

from stereogrid.camera import shared_data_dir


@pytest.fixture(scope="session")
def data_dir() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.fail(
            f"the shared data folder {d} is missing (set SG_DATA or put it at ../shared/data)"
        )
    return d
