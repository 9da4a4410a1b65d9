"""A graph service that names its implementation (`impl:`) instead of a command: the graph runs
that implementation's command, `stereogrid validate` resolves its settings, and an unknown name is
refused with the known ones listed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from stereogrid.runtime import graph

REPO = Path(__file__).resolve().parents[2]
STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def _write(tmp_path: Path, changes: str) -> Path:
    path = tmp_path / "g.json5"
    path.write_text(f'{{base: "{REPO / "deploy" / "local.json5"}", services: [{changes}]}}')
    return path


def test_impl_picks_the_implementations_command(tmp_path):
    g = graph.load(_write(tmp_path, '{id: "stereo", impl: "sgbm"}, {id: "grid", impl: "octomap"}'))
    by_id = {s.id: s for s in g.services}
    assert by_id["stereo"].command == ["stereogrid", "stereo-sgbm"]
    assert by_id["stereo"].impl == "sgbm"
    assert by_id["grid"].command == ["stereogrid", "grid-octomap"]
    assert by_id["camera"].command == ["stereogrid", "camera"]  # untouched
    # the base's settings still resolve under the second implementations' commands
    result = subprocess.run([STEREOGRID, "validate", str(tmp_path / "g.json5")],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr


def test_an_unknown_impl_is_refused_naming_the_known_ones(tmp_path):
    path = _write(tmp_path, '{id: "stereo", impl: "psmnet"}')
    with pytest.raises(graph.GraphError, match=r"'psmnet' is unknown \(known: ours, sgbm\)"):
        graph.load(path)
    result = subprocess.run([STEREOGRID, "validate", str(path)], capture_output=True, text=True,
                            timeout=60)  # fmt: skip
    assert result.returncode == 1
    assert "known: ours, sgbm" in result.stdout


def test_an_impl_for_a_service_without_implementations_is_refused(tmp_path):
    path = _write(tmp_path, '{id: "recorder", impl: "ours"}')
    with pytest.raises(graph.GraphError, match="no known implementations"):
        graph.load(path)
