"""Maps out in the formats other tools load, each read back by a library that owns its format:
OctoMap .ot (a ColorOcTree) and .bt by pyoctomap, PLY by plyfile, the ROS 2D map (PGM + YAML) by
PyYAML and OpenCV / Pillow under map_server's documented rules."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image
from plyfile import PlyData

from stereogrid.grid import EvidenceGrid, GridSpec, export

pyoctomap = pytest.importorskip("pyoctomap", reason="the bench group installs pyoctomap")

SPEC = GridSpec((0.0, -1.0, 0.0), 0.05, (40, 40, 20))
WALL_X = 1.62  # the wall's cells: x index 32
POST = (0.82, 0.3)  # a post on one side (y > 0), so that the map's two axes cannot be mirrored


def scene() -> EvidenceGrid:
    """Evidence from rays cast at a wall (x = 1.62 m, z 0.05..0.95 m) and a post in front of it
    at +y: their cells occupied, the cells the rays crossed free, the rest unknown."""
    g = EvidenceGrid(SPEC)
    rng = np.random.default_rng(0)
    o = np.array([0.1, 0.0, 0.5])
    wall = np.stack(
        [np.full(4000, WALL_X), rng.uniform(-0.9, 0.9, 4000), rng.uniform(0.05, 0.95, 4000)], 1
    )
    post = np.stack(
        [np.full(600, POST[0]), rng.uniform(-0.02, 0.02, 600) + POST[1],
         rng.uniform(0.05, 0.95, 600)], 1,
    )  # fmt: skip
    # the wall in the post's shadow is not seen
    at_post = o[1] + (wall[:, 1] - o[1]) * (POST[0] - o[0]) / (WALL_X - o[0])
    wall = wall[np.abs(at_post - POST[1]) > 0.06]
    for _ in range(3):
        g.insert_points(o, wall)
        g.insert_points(o, post)
    return g


BOX = export.Spotlight("low", (1.5, -1.0, 0.0), (1.7, 1.0, 0.3), (255, 0, 0))


def test_ot_is_a_color_octree_with_each_cells_log_odds_and_colour(tmp_path):
    g = scene()
    counts = export.export_octomap_color(g, tmp_path / "g.ot", spotlights=[BOX])
    tree = pyoctomap.ColorOcTree(0.5).read(str(tmp_path / "g.ot"))
    assert tree is not None and tree.getTreeType() == "ColorOcTree"
    assert tree.getResolution() == pytest.approx(SPEC.cell_size)
    cls = g.classify()
    assert counts == {"occupied": int((cls == 1).sum()), "free": int((cls == -1).sum())}
    assert counts["occupied"] > 300 and counts["free"] > 1000
    assert tree.getNumLeafNodes() == counts["occupied"] + counts["free"]
    xyz, rgb, units = export.occupied_points(g, spotlights=[BOX])
    red = 0
    for k in range(0, len(xyz), 7):
        node = tree.search(xyz[k])
        assert node is not None and tree.isNodeOccupied(node)
        assert node.getLogOdds() == pytest.approx(units[k] / 256.0, abs=1e-5)
        assert node.getColor() == tuple(int(c) for c in rgb[k])
        red += node.getColor() == (255, 0, 0)
    assert 0 < red < len(range(0, len(xyz), 7))  # the spotlight's cells and the others
    free = np.argwhere(cls == -1)
    for c in free[::97]:
        node = tree.search(SPEC.cell_to_world(c[None])[0])
        assert node is not None and not tree.isNodeOccupied(node)
        assert node.getOccupancy() == pytest.approx(float(g.cell_probability(c[None])[0]), abs=1e-5)
    unknown = np.argwhere(cls == 0)
    for c in unknown[:: max(1, len(unknown) // 50)]:
        assert tree.search(SPEC.cell_to_world(c[None])[0]) is None


def test_bt_and_ot_agree_on_every_classified_cell(tmp_path):
    g = scene()
    export.export_octomap(g, tmp_path / "g.bt")
    export.export_octomap_color(g, tmp_path / "g.ot")
    bt = export.read_octomap(tmp_path / "g.bt")
    ot = export.read_octomap_color(tmp_path / "g.ot")
    cls = g.classify()
    for label in (1, -1):
        for c in np.argwhere(cls == label)[::53]:
            p = SPEC.cell_to_world(c[None])[0]
            assert bt.isNodeOccupied(bt.search(p)) == ot.isNodeOccupied(ot.search(p)) == (label > 0)


def test_ply_reads_back_with_plyfile(tmp_path):
    g = scene()
    n = export.export_ply(g, tmp_path / "occ.ply", spotlights=[BOX])
    ply = PlyData.read(str(tmp_path / "occ.ply"))
    assert [e.name for e in ply.elements] == ["vertex"]
    v = ply["vertex"]
    assert [p.name for p in v.properties] == ["x", "y", "z", "red", "green", "blue"]
    xyz, rgb, _ = export.occupied_points(g, spotlights=[BOX])
    assert v.count == n == len(xyz) > 300
    got = np.stack([v["x"], v["y"], v["z"]], 1)
    np.testing.assert_allclose(got, xyz, atol=1e-6)
    np.testing.assert_array_equal(np.stack([v["red"], v["green"], v["blue"]], 1), rgb)
    near = np.minimum(np.abs(got[:, 0] - WALL_X), np.hypot(*(got[:, :2] - POST).T))
    assert near.max() < 0.1  # the wall and the post


def _map_server_load(yaml_path: Path, reader: str) -> tuple[dict, np.ndarray]:
    """nav_msgs/OccupancyGrid data as map_server (ROS 1) and nav2's map_server load a trinary
    map: occ = (255 - p) / 255 (negate 0); occupied (100) if occ > occupied_thresh, free (0) if
    occ < free_thresh, else unknown (-1); row 0 of the grid is the image's bottom row. Returns
    the description and the grid as (height, width), row j at y = origin_y + (j + 0.5) res."""
    meta = yaml.safe_load(yaml_path.read_text())
    image = yaml_path.parent / meta["image"]
    if reader == "cv2":
        p = cv2.imread(str(image), cv2.IMREAD_UNCHANGED)
    else:
        p = np.asarray(Image.open(image))
    assert p.dtype == np.uint8 and p.ndim == 2
    occ = (255.0 - p) / 255.0 if not meta["negate"] else p / 255.0
    data = np.full(p.shape, -1, dtype=np.int8)
    data[occ > meta["occupied_thresh"]] = 100
    data[occ < meta["free_thresh"]] = 0
    return meta, data[::-1]


def _band_reference(g: EvidenceGrid, lo: float, hi: float) -> np.ndarray:
    """(ny, nx) in OccupancyGrid values, column by column: 100 if a cell in the band is
    occupied, else 0 if one is free, else -1."""
    cls = g.classify()
    nx, ny, nz = SPEC.dims
    out = np.full((ny, nx), -1, dtype=np.int8)
    for i in range(nx):
        for j in range(ny):
            col = [cls[i, j, k] for k in range(nz) if lo <= SPEC.origin[2] + (k + 0.5) * 0.05 <= hi]
            if 1 in col:
                out[j, i] = 100
            elif -1 in col:
                out[j, i] = 0
    return out


@pytest.mark.parametrize("reader", ["cv2", "pillow"])
def test_ros_map_loads_as_map_server_reads_it(tmp_path, reader):
    g = scene()
    band = (0.4, 0.6)
    r = export.export_occupancy_map(g, tmp_path / "map.yaml", band)
    meta, data = _map_server_load(tmp_path / "map.yaml", reader)
    assert set(meta) == {"image", "mode", "resolution", "origin", "negate",
                         "occupied_thresh", "free_thresh"}  # fmt: skip
    assert meta["image"] == "map.pgm" and meta["mode"] == "trinary" and meta["negate"] == 0
    assert meta["resolution"] == pytest.approx(0.05)
    assert meta["origin"] == [0.0, -1.0, 0.0]
    assert data.shape == (40, 40) and (r["width"], r["height"]) == (40, 40)
    ref = _band_reference(g, *band)
    np.testing.assert_array_equal(data, ref)
    assert r["occupied"] == (ref == 100).sum() > 20 and r["free"] == (ref == 0).sum() > 200
    assert r["unknown"] == (ref == -1).sum() > 0
    # the wall's world x, through origin and resolution, is an occupied column
    i = int((WALL_X - meta["origin"][0]) // meta["resolution"])
    j = int((0.0 - meta["origin"][1]) // meta["resolution"])
    assert data[j, i] == 100 and data[j, i - 10] == 0
    # the post at +y is occupied where the map puts +y, its mirror image at -y is free
    i = int((POST[0] - meta["origin"][0]) // meta["resolution"])
    j = int((POST[1] - meta["origin"][1]) // meta["resolution"])
    j_mirror = int((-POST[1] - meta["origin"][1]) // meta["resolution"])
    assert data[j, i] == 100 and data[j_mirror, i] == 0
    # only the three values map_saver writes
    pix = cv2.imread(str(tmp_path / "map.pgm"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(pix)) <= {0, 205, 254}


def test_the_band_decides_the_2d_map(tmp_path):
    g = scene()
    # above the wall's top (0.95 m): no occupied column, the rays below do not reach
    high = export.export_occupancy_map(g, tmp_path / "high.yaml", (0.97, 1.0))
    assert high["occupied"] == 0
    low = export.export_occupancy_map(g, tmp_path / "low.yaml", (0.0, 1.0))
    assert low["occupied"] > 0
    with pytest.raises(ValueError, match=r"z band 2\.5..3 m holds no cell centre of the grid"):
        export.export_occupancy_map(g, tmp_path / "x.yaml", (2.5, 3.0))
    with pytest.raises(ValueError, match="ZMIN,ZMAX"):
        export.parse_z_band("0.1")
    with pytest.raises(ValueError, match="finite ZMIN < ZMAX"):
        export.parse_z_band("1,0.5")
    with pytest.raises(ValueError, match=r"a \.yaml file"):
        export.export_occupancy_map(g, tmp_path / "map.pgm", (0.0, 1.0))


def stereogrid(*args):
    exe = Path(sys.executable).with_name("stereogrid")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=240)


def test_cli_writes_ot_and_the_2d_map_and_refuses_a_bad_band(tmp_path):
    g = scene()
    g.save(tmp_path / "g.sggrid")
    out = tmp_path / "x"
    r = stereogrid("grid-export", str(tmp_path / "g.sggrid"), "--out", str(out), "--ot", "--pgm",
                   "--z-band", "0.4,0.6")  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert sorted(p.name for p in out.iterdir()) == ["grid.ot", "map.pgm", "map.yaml"]
    assert report["octomap_color_cells"]["occupied"] == report["occupied"]
    tree = export.read_octomap_color(out / "grid.ot")
    assert tree.getNumLeafNodes() == report["occupied"] + report["free"]
    _, data = _map_server_load(out / "map.yaml", "cv2")
    assert (data == 100).sum() == report["map2d"]["occupied"] > 20
    for args, message in (
        (["--pgm"], "--pgm needs the height band, --z-band ZMIN,ZMAX"),
        (["--pgm", "--z-band", "1,x"], "z band '1,x': expected ZMIN,ZMAX"),
        (["--pgm", "--z-band", "5,6"], "z band 5..6 m holds no cell centre"),
    ):
        r = stereogrid("grid-export", str(tmp_path / "g.sggrid"), "--out", str(tmp_path / "y"),
                       *args)  # fmt: skip
        assert r.returncode == 2, r.stdout
        assert r.stderr.startswith("grid-export: ") and message in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
