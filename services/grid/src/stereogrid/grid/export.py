"""Exports and pictures (the report's wrapfish): slice montages with metre ticks, coloured PLY,
spotlight boxes, OctoMap .bt and .ot files, ROS 2D maps (PGM + YAML) of a height band.

Slice images: white = occupied, black = empty, grey = unknown; each grey level is the occupancy
probability (0 black, 1/2 mid grey, 1 white).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.grid import EvidenceGrid, Thresholds
from stereogrid.grid.model import EVIDENCE_SCALE

AXES = "xyz"


# ---------------------------------------------------------------- colours


def evidence_colors(units: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """RGB uint8 (N, 3) for positive evidence units: dim blue-green (weak) to yellow (strong)."""
    u = np.asarray(units, dtype=np.float64)
    top = float(vmax if vmax is not None else max(1.0, np.percentile(u, 99) if len(u) else 1.0))
    x = np.clip(u / top, 0.0, 1.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0]
    return lut[(x * 255).astype(np.int64)][:, ::-1].copy()  # BGR -> RGB


@dataclass
class Spotlight:
    """A box whose occupied cells get a colour of their own (floor, chair, door ...)."""

    name: str
    min_corner: tuple[float, float, float]
    max_corner: tuple[float, float, float]
    color: tuple[int, int, int]

    @classmethod
    def from_dict(cls, data: dict) -> Spotlight:
        try:
            color = tuple(int(c) for c in data["color"])
            if len(color) != 3 or not all(0 <= c <= 255 for c in color):
                raise ValueError("color must be three integers 0..255")
            lo = tuple(float(v) for v in data["min"])
            hi = tuple(float(v) for v in data["max"])
            if len(lo) != 3 or len(hi) != 3 or any(b < a for a, b in zip(lo, hi, strict=True)):
                raise ValueError("min and max must be three numbers each, max >= min")
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"spotlight {data!r}: {exc}") from None
        return cls(str(data.get("name", "")), lo, hi, color)


def load_spotlights(path: str | Path) -> list[Spotlight]:
    import json5

    data = json5.loads(Path(path).read_text())
    boxes = data.get("spotlights", data) if isinstance(data, dict) else data
    if not isinstance(boxes, list):
        raise ValueError(f"{path}: expected a list of spotlights (or {{spotlights: [...]}})")
    return [Spotlight.from_dict(b) for b in boxes]


def occupied_points(
    grid: EvidenceGrid,
    occ_thresh: float = Thresholds.occupied,
    spotlights: list[Spotlight] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(world centres (M, 3), RGB (M, 3), evidence units (M,)) of occupied cells; a cell inside a
    spotlight box takes the box's colour (the last box listed wins)."""
    cells, units = grid.occupied_cells(occ_thresh)
    xyz = grid.spec.cell_to_world(cells)
    rgb = evidence_colors(units)
    for box in spotlights or []:
        inside = np.all((xyz >= box.min_corner) & (xyz <= box.max_corner), axis=1)
        rgb[inside] = box.color
    return xyz, rgb, units


# ---------------------------------------------------------------- PLY


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray) -> Path:
    """Binary little-endian PLY of coloured points."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(xyz)
    rec = np.zeros(
        n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    )
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["r"], rec["g"], rec["b"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment stereogrid occupied cells\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path.write_bytes(header.encode() + rec.tobytes())
    return path


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(xyz, rgb) of a PLY written by write_ply."""
    blob = Path(path).read_bytes()
    end = blob.index(b"end_header\n") + len(b"end_header\n")
    head = blob[:end].decode()
    n = int(
        next(line.split()[2] for line in head.splitlines() if line.startswith("element vertex"))
    )
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rec = np.frombuffer(blob[end:], dtype=dt, count=n)
    return np.stack([rec["x"], rec["y"], rec["z"]], 1), np.stack([rec["r"], rec["g"], rec["b"]], 1)


def export_ply(grid: EvidenceGrid, path, occ_thresh=Thresholds.occupied, spotlights=None) -> int:
    xyz, rgb, _ = occupied_points(grid, occ_thresh, spotlights)
    write_ply(path, xyz, rgb)
    return len(xyz)


# ---------------------------------------------------------------- slices


def slice_image(grid: EvidenceGrid, axis: int, index: int) -> np.ndarray:
    """One plane as a grey uint8 image, probability 0 black .. 1 white. The image is oriented for
    viewing: for z slices x runs right and y up; for x slices y right, z up; for y slices x right,
    z up."""
    plane = grid.slice(axis, index).astype(np.float64)
    img = (255.0 / (1.0 + np.exp(-plane / grid.scale))).round().astype(np.uint8)
    # plane is indexed by the two remaining axes in order; put the first along the image width
    # and the second up the image.
    return np.ascontiguousarray(img.T[::-1])


def _nice_step(span_m: float, target: int = 6) -> float:
    raw = span_m / target
    mag = 10 ** math.floor(math.log10(raw))
    for m in (1, 2, 5, 10):
        if raw <= m * mag:
            return m * mag
    return 10 * mag


def _ticked(img: np.ndarray, spec: GridSpec, axis: int, scale: int) -> np.ndarray:
    """A slice image enlarged by scale with a margin of metre ticks along both its axes."""
    h_ax, v_ax = [a for a in range(3) if a != axis]
    big = cv2.resize(
        img, (img.shape[1] * scale, img.shape[0] * scale), interpolation=cv2.INTER_NEAREST
    )
    margin_l, margin_b = 44, 26
    out = np.full((big.shape[0] + margin_b + 6, big.shape[1] + margin_l + 6), 255, np.uint8)
    out[6 : 6 + big.shape[0], margin_l : margin_l + big.shape[1]] = big
    px_per_m = scale / spec.cell_size
    font = cv2.FONT_HERSHEY_SIMPLEX
    for ax, horizontal in ((h_ax, True), (v_ax, False)):
        lo = spec.origin[ax]
        hi = lo + spec.dims[ax] * spec.cell_size
        step = _nice_step(hi - lo)
        v = math.ceil(lo / step - 1e-9) * step
        while v <= hi + 1e-9:
            off = round((v - lo) * px_per_m)
            label = f"{v:g}"
            if horizontal:
                x = margin_l + off
                y0 = 6 + big.shape[0]
                cv2.line(out, (x, y0), (x, y0 + 5), 0, 1)
                cv2.putText(out, label, (x - 8, y0 + 18), font, 0.35, 0, 1, cv2.LINE_AA)
            else:
                y = 6 + big.shape[0] - off
                cv2.line(out, (margin_l - 5, y), (margin_l, y), 0, 1)
                cv2.putText(out, label, (2, y + 4), font, 0.35, 0, 1, cv2.LINE_AA)
            v += step
    cv2.putText(out, f"{AXES[h_ax]} (m)", (out.shape[1] - 40, out.shape[0] - 3), font, 0.35, 0, 1)
    return out


def slice_montage(
    grid: EvidenceGrid,
    axis: int,
    indices: list[int] | None = None,
    columns: int = 4,
    scale: int = 2,
) -> np.ndarray:
    """A montage of slices perpendicular to axis, each labelled with its world coordinate and
    ticked in metres. Default: up to 16 planes evenly spread."""
    n = grid.spec.dims[axis]
    if indices is None:
        indices = sorted({round(float(v)) for v in np.linspace(0, n - 1, min(16, n))})
    tiles = []
    for idx in indices:
        tile = _ticked(slice_image(grid, axis, idx), grid.spec, axis, scale)
        coord = grid.spec.axis_coords(axis)[idx]
        cv2.putText(
            tile, f"{AXES[axis]} = {coord:.3f} m", (46, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, 0, 1
        )
        tiles.append(tile)
    if not tiles:
        raise ValueError("no slices to draw")
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    rows = -(-len(tiles) // columns)
    out = np.full((rows * h, min(columns, len(tiles)) * w), 255, np.uint8)
    for n_, tile in enumerate(tiles):
        r, c = divmod(n_, columns)
        out[r * h : r * h + tile.shape[0], c * w : c * w + tile.shape[1]] = tile
    return out


def write_png(path: str | Path, image: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path


def export_slices(grid: EvidenceGrid, folder, scale: int = 2) -> list[Path]:
    folder = Path(folder)
    return [
        write_png(folder / f"slices_{AXES[a]}.png", slice_montage(grid, a, scale=scale))
        for a in range(3)
    ]


# ---------------------------------------------------------------- OctoMap


def export_octomap(
    grid: EvidenceGrid,
    path: str | Path,
    occ_thresh: float = Thresholds.occupied,
    free_thresh: float = Thresholds.free,
) -> dict[str, int]:
    """An OctoMap .bt (binary, max-likelihood occupied/free) of the grid's classified cells, via
    pyoctomap. OctoMap keys cells by their centres at the same resolution; our grid's origin need
    not sit on OctoMap's lattice, so each cell centre lands in the OctoMap voxel containing it."""
    try:
        import pyoctomap
    except ImportError as exc:  # pragma: no cover - the bench group installs it
        raise RuntimeError(
            "the OctoMap export needs pyoctomap (the 'bench' dependency group)"
        ) from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    classes = grid.classify(occ_thresh, free_thresh)
    tree = pyoctomap.OcTree(grid.spec.cell_size)
    counts = {}
    for label, occupied in ((-1, False), (1, True)):
        cells = np.argwhere(classes == label)
        xyz = np.ascontiguousarray(grid.spec.cell_to_world(cells), dtype=np.float64)
        if len(xyz):
            tree.updateNodes(xyz, occupied, lazy_eval=True)
        counts["occupied" if occupied else "free"] = len(cells)
    tree.updateInnerOccupancy()
    tree.toMaxLikelihood()
    if not tree.writeBinary(str(path)):
        raise OSError(f"OctoMap could not write {path}")
    return counts


def read_octomap(path: str | Path):
    import pyoctomap

    tree = pyoctomap.OcTree(0.1)
    if not tree.readBinary(str(path)):
        raise ValueError(f"{path} is not a readable OctoMap .bt file")
    return tree


def export_octomap_color(
    grid: EvidenceGrid,
    path: str | Path,
    occ_thresh: float = Thresholds.occupied,
    free_thresh: float = Thresholds.free,
    spotlights: list[Spotlight] | None = None,
) -> dict[str, int]:
    """An OctoMap .ot (the full format: a ColorOcTree) of the grid's classified cells, via
    pyoctomap. Unlike the .bt's one bit per cell, each node keeps the cell's own log-odds
    (evidence units / EVIDENCE_SCALE: OctoMap's natural-log odds, unclamped), so a reader's
    getOccupancy() is our probability, and each occupied cell carries the PLY's colour (evidence,
    or its spotlight's). Free cells carry no colour. Cells between the thresholds are left out
    (unknown), as in the .bt; cell centres land in the OctoMap voxels containing them."""
    try:
        import pyoctomap
    except ImportError as exc:  # pragma: no cover - the bench group installs it
        raise RuntimeError(
            "the OctoMap export needs pyoctomap (the 'bench' dependency group)"
        ) from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tree = pyoctomap.ColorOcTree(grid.spec.cell_size)
    xyz_occ, rgb, units = occupied_points(grid, occ_thresh, spotlights)
    free_cells = np.argwhere(grid.classify(occ_thresh, free_thresh) == -1)
    xyz_free = grid.spec.cell_to_world(free_cells)
    free_units = grid.data[free_cells[:, 0], free_cells[:, 1], free_cells[:, 2]]
    for xyz, values, colours in ((xyz_free, free_units, None), (xyz_occ, units, rgb)):
        xyz = np.ascontiguousarray(xyz, dtype=np.float64)
        values = np.asarray(values, dtype=np.float64) / EVIDENCE_SCALE
        for k in range(len(xyz)):
            node = tree.updateNode(xyz[k], 0.0, lazy_eval=True)
            node.setLogOdds(float(values[k]))
            if colours is not None:
                node.setColor(int(colours[k, 0]), int(colours[k, 1]), int(colours[k, 2]))
    tree.updateInnerOccupancy()
    if not tree.write(str(path)):
        raise OSError(f"OctoMap could not write {path}")
    return {"occupied": len(xyz_occ), "free": len(free_cells)}


def read_octomap_color(path: str | Path):
    """The ColorOcTree of an .ot file (pyoctomap reads the tree type from the file)."""
    import pyoctomap

    tree = pyoctomap.ColorOcTree(0.1).read(str(path))
    if tree is None:
        raise ValueError(f"{path} is not a readable OctoMap .ot file")
    return tree


# ---------------------------------------------------------------- 2D occupancy map (ROS)

# The values ROS's map_saver writes and map_server reads back (trinary): occupied black, free
# near-white, unknown grey; with its thresholds, each value falls clearly on one side of each.
MAP_OCCUPIED, MAP_FREE, MAP_UNKNOWN = 0, 254, 205
MAP_OCCUPIED_THRESH, MAP_FREE_THRESH = 0.65, 0.196


def parse_z_band(text: str) -> tuple[float, float]:
    """'ZMIN,ZMAX' (metres) as two floats; ValueError with what is wrong."""
    parts = str(text).split(",")
    try:
        lo, hi = (float(v) for v in parts)
    except ValueError:
        raise ValueError(f"z band {text!r}: expected ZMIN,ZMAX in metres, e.g. 0.1,1.5") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"z band {text!r}: needs finite ZMIN < ZMAX")
    return lo, hi


def project_band(
    grid: EvidenceGrid,
    z_band: tuple[float, float],
    occ_thresh: float = Thresholds.occupied,
    free_thresh: float = Thresholds.free,
) -> np.ndarray:
    """int8 (nx, ny): a column is occupied (1) if any of its cells whose centre lies in the
    height band is occupied, else free (-1) if any of them is free, else unknown (0)."""
    lo, hi = (float(v) for v in z_band)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"z band {z_band!r}: needs finite ZMIN < ZMAX")
    z = grid.spec.axis_coords(2)
    inside = (z >= lo) & (z <= hi)
    if not inside.any():
        z0 = grid.spec.origin[2]
        z1 = z0 + grid.spec.dims[2] * grid.spec.cell_size
        raise ValueError(
            f"z band {lo:g}..{hi:g} m holds no cell centre of the grid (its cells span "
            f"{z0:g}..{z1:g} m, centres {z[0]:g}..{z[-1]:g} m)"
        )
    classes = grid.classify(occ_thresh, free_thresh)[:, :, inside]
    out = np.zeros(classes.shape[:2], dtype=np.int8)
    out[(classes == -1).any(axis=2)] = -1
    out[(classes == 1).any(axis=2)] = 1
    return out


def export_occupancy_map(
    grid: EvidenceGrid,
    yaml_path: str | Path,
    z_band: tuple[float, float],
    occ_thresh: float = Thresholds.occupied,
    free_thresh: float = Thresholds.free,
) -> dict:
    """A ROS map (nav_msgs/OccupancyGrid as map_server and nav2's map_server load it): a PGM
    beside a YAML (image, mode trinary, resolution, origin [x, y, yaw], negate 0,
    occupied_thresh, free_thresh). The height band's columns (project_band): occupied 0, free
    254, unknown 205. The image's bottom row is the grid's y index 0 and its left column x index
    0; origin is the corner of cell (0, 0), the map_server convention (the pose of the lower-left
    pixel). Returns the cell counts and the two paths."""
    import yaml

    yaml_path = Path(yaml_path)
    if yaml_path.suffix not in (".yaml", ".yml"):
        raise ValueError(f"{yaml_path}: a ROS map's description is a .yaml file")
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    columns = project_band(grid, z_band, occ_thresh, free_thresh)
    img = np.full(columns.shape, MAP_UNKNOWN, dtype=np.uint8)
    img[columns == 1] = MAP_OCCUPIED
    img[columns == -1] = MAP_FREE
    img = np.ascontiguousarray(img.T[::-1])  # rows: y down from the top; columns: x
    pgm = yaml_path.with_suffix(".pgm")
    header = f"P5\n# stereogrid occupancy map, z {z_band[0]:g}..{z_band[1]:g} m\n"
    pgm.write_bytes(f"{header}{img.shape[1]} {img.shape[0]}\n255\n".encode() + img.tobytes())
    meta = {
        "image": pgm.name,
        "mode": "trinary",
        "resolution": float(grid.spec.cell_size),
        "origin": [float(grid.spec.origin[0]), float(grid.spec.origin[1]), 0.0],
        "negate": 0,
        "occupied_thresh": MAP_OCCUPIED_THRESH,
        "free_thresh": MAP_FREE_THRESH,
    }
    yaml_path.write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
    return {
        "yaml": str(yaml_path),
        "pgm": str(pgm),
        "width": int(img.shape[1]),
        "height": int(img.shape[0]),
        "occupied": int((columns == 1).sum()),
        "free": int((columns == -1).sum()),
        "unknown": int((columns == 0).sum()),
    }
