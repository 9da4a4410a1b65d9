"""The multi-room floor: its exact truth where walls, doorways and the corridor are, its routes for
one and two robots, sim:floor as a source, and the truth built from views made once (tiles)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.camera import SourceError, open_source, worlds


@pytest.fixture(scope="module")
def scene():
    return worlds.floor(0)


def _occupied_at(scene, x, y, z, cell=0.05) -> bool:
    """Whether the cell of `cell` metres whose centre is (x, y, z) holds a surface (a cell inside a
    solid holds none: the truth is surfaces)."""
    origin = (x - cell / 2, y - cell / 2, z - cell / 2)
    return bool(scene.occupied(origin, cell, (1, 1, 1))[0, 0, 0])


def test_floor_truth_walls_doors_corridor(scene):
    assert np.allclose(scene.bounds, [[0, 0, 0], [50, 30, 3]])
    c0, c1 = worlds.FLOOR_CORRIDOR
    # the corridor's walls (their faces, 5 cm from the wall lines), a doorway in each: open
    # below the lintel, wall above it
    assert _occupied_at(scene, 1.0, c0 + 0.05, 1.0) and _occupied_at(scene, 1.0, c1 - 0.05, 1.0)
    assert not _occupied_at(scene, 1.0, c0 + 0.5, 1.0)
    xa = worlds.FLOOR_SOUTH_DOORS[0] + worlds.FLOOR_DOOR_W / 2
    assert not _occupied_at(scene, xa, c0 + 0.05, 1.0)
    assert _occupied_at(scene, xa, c0 + 0.05, worlds.FLOOR_DOOR_H + 0.3)
    xn = worlds.FLOOR_NORTH_DOORS[2] + worlds.FLOOR_DOOR_W / 2
    assert not _occupied_at(scene, xn, c1 - 0.05, 1.0)
    # the corridor's air, the tiled floor and the ceiling
    assert not _occupied_at(scene, 20.0, 15.0, 1.5)
    assert _occupied_at(scene, 20.0, 15.0, -0.001, cell=0.02)
    assert _occupied_at(scene, 20.0, 15.0, worlds.FLOOR_CEILING + 0.001, cell=0.02)
    # a wall between two south rooms with its side doorway
    x = worlds.FLOOR_SOUTH_EDGES[2]
    y = worlds.FLOOR_SIDE_DOORS[1] + worlds.FLOOR_DOOR_W / 2
    assert _occupied_at(scene, x + 0.05, 11.0, 1.0) and not _occupied_at(scene, x + 0.05, y, 1.0)
    # rooms differ: no two rooms' occupied layouts are the same at 10 cm
    cell = 0.1
    layouts = []
    for k in range(4):
        x0 = worlds.FLOOR_SOUTH_EDGES[k]
        occ = scene.occupied((x0 + 0.2, 0.2, 0.05), cell, (60, 120, 15))
        layouts.append(occ)
    for i in range(4):
        for j in range(i + 1, 4):
            assert (layouts[i] != layouts[j]).sum() > 500


@pytest.mark.parametrize("route", ["long", "robot1", "robot2"])
def test_floor_routes(route):
    poses = worlds.floor_route(route, 0)
    assert len(poses) > 50
    xy = np.array([T[:2, 3] for T in poses])
    assert (xy > 0.5).all() and (xy[:, 0] < 49.5).all() and (xy[:, 1] < 29.5).all()
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert steps.max() <= worlds.FLOOR_STEP_M * 1.5
    yaw = np.array([math.atan2(T[1, 0], T[0, 0]) for T in poses])
    turn = np.abs((np.diff(yaw) + math.pi) % (2 * math.pi) - math.pi)
    assert np.degrees(turn).max() <= worlds.FLOOR_TURN_DEG + 1e-6


def test_robot_routes_overlap_and_seed_moves_the_start():
    r1, r2 = (np.array([T[:2, 3] for T in worlds.floor_route(r, 0)]) for r in ("robot1", "robot2"))
    # they share stretches (within a metre of each other) and each has its own
    d = np.linalg.norm(r1[:, None] - r2[None], axis=2).min(axis=1)
    assert 0.3 < np.mean(d < 1.0) < 1.0
    starts = [worlds.floor_route("robot2", s)[0] for s in range(5)]
    moved = [np.linalg.norm(s[:3, 3] - starts[0][:3, 3]) for s in starts[1:]]
    assert min(moved) > 0.01
    with pytest.raises(ValueError, match="unknown"):
        worlds.floor_route("robot3", 0)


def test_sim_floor_source():
    src = open_source("sim:floor?route=robot1&frames=2", seed=1, width=96, height=72)
    assert src.name == "sim:floor" and len(src) == 2
    pair = src[0]
    assert pair.left.shape == (72, 96)
    # a closed building: every pixel sees a surface within the floor
    assert np.isfinite(pair.gt.depth_left).all() and pair.gt.depth_left.max() < 60
    assert pair.left.std() > 3  # textured walls and floor
    np.testing.assert_allclose(pair.T_world_rig_truth[2, 3], 1.25)
    with pytest.raises(SourceError, match="route"):
        open_source("sim:floor?route=robot9")
    with pytest.raises(SourceError, match="route"):
        open_source("sim:office?route=robot1")


def test_truth_from_views_made_once():
    """ground_truth_grid with views from truth_views equals the one that renders its own, and a
    depth limit only takes cells away from the visible ones."""
    src = open_source("sim:floor?route=robot1&frames=3", seed=0, width=96, height=72)
    sc = src.scene
    origin, cell, dims = (5.0, 13.2, 0.0), 0.1, (100, 36, 28)
    occ, free, vis = sc.ground_truth_grid(origin, cell, dims, poses=src.poses_truth, rig=src.rig)
    views = sc.truth_views(src.rig, src.poses_truth)
    assert len(views) == 6
    occ2, free2, vis2 = sc.ground_truth_grid(origin, cell, dims, views=views)
    assert (occ == occ2).all() and (free == free2).all() and (vis == vis2).all()
    assert vis.sum() > 1000
    _, _free3, vis3 = sc.ground_truth_grid(origin, cell, dims, views=views, max_depth_m=2.0)
    assert 0 < vis3.sum() < vis.sum() and not (vis3 & ~vis).any()
    _, _, vis4 = sc.ground_truth_grid(origin, cell, dims, views=views.subset([0, 1]))
    assert vis4.sum() < vis.sum()
