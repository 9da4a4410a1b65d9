"""The OctoMap grid (`stereogrid grid-octomap`) passes the grid contract's kit, started by the kit
itself as a process (`stereogrid conform grid --start octomap`), and refuses what it cannot do."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from stereogrid.cli import conform
from tests.conftest import require_pyoctomap

REPO = Path(__file__).resolve().parents[2]
STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def test_octomap_grid_passes_the_grid_contract():
    require_pyoctomap()
    report = conform.run("grid", start="octomap", startup_s=90, step_s=30, cwd=str(REPO))
    print(report.table())
    assert report.passed, report.failed
    names = [c.name for c in report.checks]
    assert {"units and frames", "region query", "stops on SIGTERM", "rejects bad input"} <= set(
        names
    )
    # its cells sit where the office's surfaces are: the kit measured it
    assert report.figures["endpoint_cells_positive"] >= 0.9
    assert report.figures["midray_cells_negative"] >= 0.9


def test_octomap_grid_refuses_forgetting_with_a_sentence():
    result = subprocess.run(
        [STEREOGRID, "grid-octomap", "--set", "forgetting.enabled=true"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert "OctoMap does not forget" in result.stderr


def test_conform_names_octomap_among_the_grids_implementations():
    result = subprocess.run([STEREOGRID, "conform", "grid", "--start", "nosuch", "--json"],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert "(ours, octomap)" in result.stderr
    assert "Traceback" not in result.stderr
