"""Path sampling: lines, arcs, turns in place; spacing of at most one cell for every robot point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.geometry.path2d import path_length
from stereogrid.planner import Arc, Line, Path, sample_path


def _max_point_step(poses, radius):
    """Largest displacement of any point within `radius` of the origin between two poses (bound)."""
    d = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    dth = np.abs((np.diff(poses[:, 2]) + np.pi) % (2 * np.pi) - np.pi)
    return float((d + radius * dth).max()) if len(d) else 0.0


def test_line_samples_evenly_and_ends_exactly():
    p = Path((0.0, 0.0, 0.0), [Line((1.0, 0.5, 1.0))])
    poses, seg = sample_path(p, 0.025, 0.3)
    assert np.allclose(poses[0], (0, 0, 0)) and np.allclose(poses[-1], (1.0, 0.5, 1.0))
    assert _max_point_step(poses, 0.3) <= 0.025 + 1e-12
    assert seg[0] == -1 and np.all(seg[1:] == 0)
    assert p.length() == pytest.approx(math.hypot(1.0, 0.5))


def test_arc_follows_the_circle():
    L, tau = 1.2, math.pi / 2
    p = Path((1.0, 2.0, 0.3), [Arc(L, tau)])
    poses, _ = sample_path(p, 0.02, 0.25)
    rad = L / tau
    centre = np.array([1.0 - rad * math.sin(0.3), 2.0 + rad * math.cos(0.3)])
    np.testing.assert_allclose(np.hypot(*(poses[:, :2] - centre).T), rad, atol=1e-12)
    assert poses[-1, 2] == pytest.approx(0.3 + tau)
    assert _max_point_step(poses, 0.25) <= 0.02 + 1e-12
    assert path_length(poses) == pytest.approx(L, rel=1e-3)
    assert p.length() == pytest.approx(L)


def test_turn_in_place_and_backwards_and_straight_arc():
    poses, _ = sample_path(Path((1, 1, 0), [Arc(0.0, -math.pi)]), 0.01, 0.5)
    assert np.allclose(poses[:, :2], 1.0)
    assert len(poses) >= math.ceil(0.5 * math.pi / 0.01) + 1
    assert _max_point_step(poses, 0.5) <= 0.01 + 1e-12
    back, _ = sample_path(Path((1, 1, 0), [Arc(-0.5, 0.0)]), 0.05, 0.2)
    assert back[-1, 0] == pytest.approx(0.5) and back[-1, 1] == pytest.approx(1.0)
    line, _ = sample_path(Path((0, 0, math.pi / 2), [Line((0, 0, math.pi / 2 + 0.2))]), 0.05, 1.0)
    assert np.allclose(line[:, :2], 0.0) and len(line) == 5


def test_segments_chain_and_headings_wrap():
    p = Path((0, 0, 3.0), [Line((0.5, 0, -3.0)), Arc(0.5, 1.0), Line((2, 2, 0))])
    poses, seg = sample_path(p, 0.05, 0.3)
    assert set(np.unique(seg).tolist()) == {-1, 0, 1, 2}
    assert np.all(np.abs(poses[:, 2]) <= math.pi)
    # the heading turned the short way (through pi), not the long way
    first = poses[seg == 0]
    assert np.all(np.abs(first[:, 2]) >= 3.0 - 1e-9)
    assert _max_point_step(poses, 0.3) <= 0.05 + 1e-12


def test_empty_path_is_its_start():
    poses, seg = sample_path(Path((1, 2, 3)), 0.05, 0.3)
    assert poses.shape == (1, 3) and seg.tolist() == [-1]
    assert Path((1, 2, 3)).length() == 0.0


@pytest.mark.parametrize(
    "path, match",
    [
        (Path((np.nan, 0, 0)), "start"),
        (Path((0, 0, 0), [Line((1, np.inf, 0))]), "line end"),
        (Path((0, 0, 0), [Arc(np.nan, 0.1)]), "arc"),
        (Path((0, 0, 0), ["north"]), "not a Line"),
    ],
)
def test_invalid_paths_are_refused(path, match):
    with pytest.raises(ValueError, match=match):
        sample_path(path, 0.05, 0.3)


def test_bad_spacing_and_huge_paths_are_refused():
    with pytest.raises(ValueError, match="spacing"):
        sample_path(Path((0, 0, 0)), 0.0, 0.3)
    with pytest.raises(ValueError, match="spacing"):
        sample_path(Path((0, 0, 0)), float("nan"), 0.3)
    with pytest.raises(ValueError, match="split"):
        sample_path(Path((0, 0, 0), [Line((1e6, 0, 0))]), 0.01, 0.3)
