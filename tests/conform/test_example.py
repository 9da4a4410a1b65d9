"""examples/stereo_service.py, a stereo service written from the contract alone, passes
`stereogrid conform stereo`, run as a user would run it."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

from tests.conftest import REPO

EXAMPLE = REPO / "examples" / "stereo_service.py"


def test_the_example_uses_only_zenoh_the_generated_code_and_numpy():
    tree = ast.parse(EXAMPLE.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module)
    stdlib = {"os", "signal", "threading", "time"}
    assert imported - stdlib == {"numpy", "zenoh", "stereogrid.v1"}


def test_the_example_passes_stereogrid_conform_stereo():
    out = subprocess.run(
        [sys.executable, "-m", "stereogrid.cli.main", "conform", "stereo", "--robot",
         "conform_example", "--start", "examples/stereo_service.py", "--json",
         "--startup-timeout", "30", "--step-timeout", "30"],
        cwd=REPO, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    lines = out.stdout.strip().splitlines()
    result = json.loads(lines[-1])
    assert result["passed"] is True, out.stdout + out.stderr[-2000:]
    assert result["failed"] == [] and result["checks"] >= 14
    assert out.returncode == 0
    table = "\n".join(lines[:-1])
    assert "examples/stereo_service.py" in table and "PASSED: 14 of 14" in table
    assert "FAIL " not in table
