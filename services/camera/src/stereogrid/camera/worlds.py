"""The report's two scenes, built from primitives: the 6 × 6 × 2 m office and the 8 × 8 m lab,
with their rig poses. World: x east, y north, z up; the office's region of interest is
[0, 6] × [0, 6] × [0, 2] m, the lab's [0, 8] × [0, 8] × [0, 2] m.
"""

from __future__ import annotations

import math

import numpy as np

from stereogrid import geometry
from stereogrid.camera.scene import (
    BOOKS,
    CARPET,
    CARPET_TEXTURED,
    CEILING,
    COAT,
    CONCRETE,
    DOOR,
    FABRIC,
    METAL,
    POSTER,
    TILES,
    WALL,
    WOOD,
    Material,
    Scene,
    SceneBuilder,
)

# ----------------------------------------------------------------------- furniture


def office_chair(
    b: SceneBuilder, name: str, x: float, y: float, yaw: float, fabric: Material = FABRIC
):
    """A five-star wheeled office chair facing `yaw` (radians): base, column, seat, back, arm rests."""
    b.begin(name)
    Rz = geometry.rot_z(yaw)

    def at(lx, ly, lz):
        return np.array([x, y, 0.0]) + Rz @ np.array([lx, ly, lz])

    for k in range(5):
        a = yaw + k * 2 * math.pi / 5 + 0.3
        d = np.array([math.cos(a), math.sin(a), 0.0])
        b.box(
            np.array([x, y, 0.085]) + 0.16 * d,
            (0.16, 0.022, 0.016),
            METAL,
            R=geometry.rot_z(a),
            label=f"{name}/leg",
        )
        b.sphere(np.array([x, y, 0.03]) + 0.31 * d, 0.03, METAL, label=f"{name}/caster")
    b.cylinder((x, y, 0.085), 0.045, 0.03, METAL, label=f"{name}/hub")
    b.cylinder((x, y, 0.26), 0.025, 0.16, METAL, label=f"{name}/column")
    b.box(at(0.0, 0.0, 0.46), (0.24, 0.24, 0.045), fabric, R=Rz, label=f"{name}/seat")
    # back, leaning 10 degrees
    Rb = Rz @ geometry.rot_y(-math.radians(10))
    b.box(at(-0.27, 0.0, 0.82), (0.035, 0.22, 0.26), fabric, R=Rb, label=f"{name}/back")
    b.box(at(-0.23, 0.0, 0.55), (0.02, 0.04, 0.07), METAL, R=Rz, label=f"{name}/back_bar")
    for side in (-1.0, 1.0):
        b.box(at(0.0, side * 0.27, 0.67), (0.14, 0.03, 0.015), METAL, R=Rz, label=f"{name}/arm")
        b.box(
            at(-0.06, side * 0.27, 0.58),
            (0.015, 0.015, 0.075),
            METAL,
            R=Rz,
            label=f"{name}/arm_post",
        )
    b.end()


def table(b: SceneBuilder, name: str, x0, y0, x1, y1, height: float, top: Material = WOOD):
    b.begin(name)
    b.box_between((x0, y0, height - 0.04), (x1, y1, height), top, label=f"{name}/top")
    for lx in (x0 + 0.03, x1 - 0.03):
        for ly in (y0 + 0.03, y1 - 0.03):
            b.box(
                (lx, ly, (height - 0.04) / 2),
                (0.02, 0.02, (height - 0.04) / 2),
                METAL,
                label=f"{name}/leg",
            )
    b.end()


def cabinet(
    b: SceneBuilder,
    name: str,
    x0,
    y0,
    x1,
    y1,
    height: float,
    *,
    open_door: bool,
    shelves=(),
    coat=False,
    seed=0,
):
    """A cabinet against a wall at y1 (its back), front facing -y. Open: its door stands open,
    its shelves hold small objects and, with coat, a wrinkled coat hangs in its right half."""
    t = 0.02
    b.begin(name)
    b.box_between((x0, y1 - t, 0.0), (x1, y1, height), WOOD, label=f"{name}/back")
    b.box_between((x0, y0, 0.0), (x0 + t, y1 - t, height), WOOD, label=f"{name}/side")
    b.box_between((x1 - t, y0, 0.0), (x1, y1 - t, height), WOOD, label=f"{name}/side")
    b.box_between((x0 + t, y0, height - t), (x1 - t, y1 - t, height), WOOD, label=f"{name}/top")
    b.box_between((x0 + t, y0, 0.0), (x1 - t, y1 - t, 0.08), WOOD, label=f"{name}/base")
    rng = np.random.default_rng(seed)
    width = x1 - x0
    if not open_door:
        b.box_between((x0 + t, y0 - t, 0.08), (x1 - t, y0, height - t), WOOD, label=f"{name}/door")
        b.end()
        return
    xs = x0 + width * (0.5 if coat else 1.0)
    if coat:
        b.box_between(
            (xs - t / 2, y0, 0.08), (xs + t / 2, y1 - t, height - t), WOOD, label=f"{name}/divider"
        )
    for zs in shelves:
        b.box_between((x0 + t, y0, zs - t), (xs - t / 2, y1 - t, zs), WOOD, label=f"{name}/shelf")
        # small objects on the shelf: books, a can, a ball
        cur = x0 + t + 0.03
        while cur < xs - 0.12:
            w = float(rng.uniform(0.03, 0.07))
            h = float(rng.uniform(0.15, 0.28))
            d = float(rng.uniform(0.15, 0.25))
            if rng.uniform() < 0.25:
                r = float(rng.uniform(0.03, 0.05))
                b.cylinder(
                    (cur + r, y1 - t - 0.05 - r, zs + h / 2), r, h / 2, METAL, label=f"{name}/can"
                )
                cur += 2 * r + 0.02
            else:
                b.box_between(
                    (cur, y1 - t - 0.02 - d, zs),
                    (cur + w, y1 - t - 0.02, zs + h),
                    BOOKS,
                    label=f"{name}/book",
                )
                cur += w + 0.005
        b.sphere((xs - 0.08, y0 + 0.09, zs + 0.06), 0.06, FABRIC, label=f"{name}/ball")
    # the open door, hinged at the left front corner and swung 110 degrees
    ang = math.radians(-110)
    dirv = np.array([math.cos(ang), math.sin(ang), 0.0])
    dw = width
    hinge = np.array([x0, y0, 0.0])
    centre = hinge + dirv * (dw / 2) + np.array([0, 0, height / 2])
    b.box(
        centre,
        (dw / 2, t / 2, height / 2 - 0.01),
        WOOD,
        R=geometry.rot_z(ang),
        label=f"{name}/door",
    )
    b.end()
    if coat:
        b.begin(f"{name}_coat")
        b.box_between(
            (xs + 0.02, y1 - 0.30, height - 0.12),
            (x1 - 0.04, y1 - 0.28, height - 0.10),
            METAL,
            label="coat/rail",
        )
        # wrinkled coat: a zig-zag of folded panels with sleeves
        cx0, cx1 = xs + 0.06, x1 - 0.06
        n = 7
        wpanel = (cx1 - cx0) / n
        ztop, zbot = height - 0.16, height - 1.05
        for k in range(n):
            ang = math.radians(28.0 if k % 2 == 0 else -28.0) + float(rng.normal(0, 0.05))
            cxk = cx0 + (k + 0.5) * wpanel
            b.box(
                (cxk, y1 - 0.29, (ztop + zbot) / 2 + float(rng.normal(0, 0.02))),
                (wpanel / 2 / math.cos(ang), 0.012, (ztop - zbot) / 2),
                COAT,
                R=geometry.rot_z(ang),
                label="coat/panel",
            )
        for sx in (cx0 + 0.02, cx1 - 0.02):
            b.cylinder((sx, y1 - 0.32, ztop - 0.35), 0.045, 0.28, COAT, label="coat/sleeve")
        b.end()


def _room(b: SceneBuilder, x0, y0, x1, y1, ceiling_z, floor: Material, door=None):
    """Floor, ceiling and four walls 10 cm thick around [x0, x1] × [y0, y1]; door = (xa, xb, h) in
    the north wall."""
    T = 0.1
    b.begin("floor")
    b.box_between((x0 - T, y0 - T, -0.1), (x1 + T, y1 + T, 0.0), floor, label="floor")
    b.begin("ceiling")
    b.box_between(
        (x0 - T, y0 - T, ceiling_z), (x1 + T, y1 + T, ceiling_z + 0.1), CEILING, label="ceiling"
    )
    b.begin("walls")
    b.box_between((x0 - T, y0 - T, 0.0), (x0, y1 + T, ceiling_z), WALL, label="wall/west")
    b.box_between((x1, y0 - T, 0.0), (x1 + T, y1 + T, ceiling_z), WALL, label="wall/east")
    b.box_between((x0, y0 - T, 0.0), (x1, y0, ceiling_z), WALL, label="wall/south")
    if door is None:
        b.box_between((x0, y1, 0.0), (x1, y1 + T, ceiling_z), WALL, label="wall/north")
    else:
        xa, xb, h = door
        b.box_between((x0, y1, 0.0), (xa, y1 + T, ceiling_z), WALL, label="wall/north")
        b.box_between((xb, y1, 0.0), (x1, y1 + T, ceiling_z), WALL, label="wall/north")
        b.box_between((xa, y1, h), (xb, y1 + T, ceiling_z), WALL, label="wall/lintel")
    b.end()


# ----------------------------------------------------------------------- the office


OFFICE_BOUNDS = np.array([[0.0, 0.0, 0.0], [6.0, 6.0, 2.0]])
OFFICE_DOOR = (4.3, 5.2, 2.05)


CARPETS = {"weak": CARPET, "textured": CARPET_TEXTURED}


def office(seed: int = 0, carpet: str = "weak") -> Scene:
    """The report's office: carpet, plain walls, an open door onto a tiled corridor, two office chairs,
    two cabinets (one open with shelves, small objects and a coat), a tall table. carpet: "weak"
    (a pattern finer than the cameras resolve, plus faint blotches) or "textured" (see CARPETS)."""
    if carpet not in CARPETS:
        raise ValueError(f"office carpet {carpet!r} is unknown (known: {', '.join(CARPETS)})")
    b = SceneBuilder(seed)
    ceiling = 2.6
    _room(b, 0.0, 0.0, 6.0, 6.0, ceiling, CARPETS[carpet], door=OFFICE_DOOR)
    xa, xb, _ = OFFICE_DOOR
    # the corridor beyond the open door: tiled floor, plain walls
    b.begin("corridor")
    b.box_between((2.8, 6.1, -0.1), (6.2, 8.6, 0.0), TILES, label="corridor/floor")
    b.box_between((2.8, 8.5, 0.0), (6.2, 8.6, ceiling), WALL, label="corridor/wall")
    b.box_between((2.7, 6.1, 0.0), (2.8, 8.6, ceiling), WALL, label="corridor/wall")
    b.box_between((6.1, 6.1, 0.0), (6.2, 8.6, ceiling), WALL, label="corridor/wall")
    b.box_between((2.8, 6.1, ceiling), (6.2, 8.6, ceiling + 0.1), CEILING, label="corridor/ceiling")
    b.end()
    # the open door, hinged at the doorway's east jamb, swung 100 degrees into the room
    b.begin("door")
    ang = math.radians(180 + 80)
    dirv = np.array([math.cos(ang), math.sin(ang), 0.0])
    w = xb - xa - 0.02
    hinge = np.array([xb - 0.01, 6.0 - 0.03, 0.0])
    b.box(
        hinge + dirv * w / 2 + np.array([0, 0, 1.02]),
        (w / 2, 0.02, 1.01),
        DOOR,
        R=geometry.rot_z(ang),
        label="door",
    )
    b.end()
    cabinet(b, "cabinet_closed", 0.3, 5.45, 1.2, 6.0, 1.6, open_door=False, seed=seed)
    cabinet(
        b,
        "cabinet_open",
        1.7,
        5.4,
        2.7,
        6.0,
        1.8,
        open_door=True,
        shelves=(0.45, 0.85),
        coat=True,
        seed=seed + 1,
    )
    table(b, "table", 3.2, 4.5, 4.0, 5.2, 1.05)
    b.begin("table_box")
    b.box_between((3.4, 4.7, 1.05), (3.7, 4.95, 1.25), BOOKS, label="table/box")
    b.end()
    office_chair(b, "chair_1", 2.3, 3.7, math.radians(-100))
    office_chair(
        b, "chair_2", 4.4, 3.4, math.radians(-60), fabric=Material(0.30, FABRIC.texture, 0.35, 0.02)
    )
    lights = [(2.0, 2.5, 2.5, 0.8), (4.0, 4.5, 2.5, 0.8)]
    return b.build(lights, ambient=0.38, name="office", bounds=OFFICE_BOUNDS)


def office_poses() -> list[np.ndarray]:
    """The 20 nominal rig poses: a 5 × 4 grid of 50 cm steps, all looking north (+y), rig frame at
    the left camera, 1.25 m high (tilt is in T_rig_left)."""
    poses = []
    for y in (0.6, 1.1, 1.6, 2.1):
        for x in (2.0, 2.5, 3.0, 3.5, 4.0):
            poses.append(geometry.rig_pose(x, y, 1.25, math.pi / 2))
    return poses


def office_motion(n_frames: int) -> list[np.ndarray]:
    """The moving-object variant: chair_2 rolls 1.2 m west and turns 60 degrees over the sequence
    (T_new_old per frame, frame 0 = identity)."""
    out = []
    start = np.array([4.4, 3.4, 0.0])
    for k in range(n_frames):
        f = k / max(n_frames - 1, 1)
        T_move = geometry.transform(geometry.rot_z(math.radians(60) * f), (-1.2 * f, 0.0, 0.0))
        # turn about the chair's own column, then roll
        T = (
            geometry.transform(t=start + T_move[:3, 3])
            @ geometry.transform(T_move[:3, :3])
            @ geometry.transform(t=-start)
        )
        out.append(T)
    return out


# ----------------------------------------------------------------------- the lab

LAB_BOUNDS = np.array([[0.0, 0.0, 0.0], [8.0, 8.0, 2.0]])


def lab(seed: int = 0) -> Scene:
    """The report's second set: an 8 × 8 m lab with benches, shelves, boxes, chairs and a pillar."""
    b = SceneBuilder(seed)
    _room(b, 0.0, 0.0, 8.0, 8.0, 3.0, CONCRETE)
    b.begin("posters")
    b.box_between((2.0, 7.97, 1.0), (3.2, 8.0, 1.8), POSTER, label="poster")
    b.box_between((0.0, 3.0, 0.9), (0.03, 4.2, 1.7), POSTER, label="poster")
    b.box_between((5.0, 0.0, 1.1), (6.0, 0.03, 1.9), POSTER, label="poster")
    b.end()
    table(b, "bench_north", 4.0, 7.2, 7.6, 7.95, 0.9)
    table(b, "bench_west", 0.05, 5.0, 0.8, 7.5, 0.9)
    table(b, "desk", 3.0, 1.0, 4.6, 1.8, 0.75)
    cabinet(b, "shelf_east", 7.5, 1.5, 8.0, 3.0, 1.9, open_door=False, seed=seed + 3)
    cabinet(b, "shelf_south", 0.8, 0.0, 2.2, 0.5, 1.8, open_door=False, seed=seed + 4)
    rng = np.random.default_rng(seed + 11)
    b.begin("boxes")
    for x, y, s in ((5.8, 5.3, 0.5), (6.3, 5.5, 0.35), (1.5, 2.2, 0.45), (6.8, 4.2, 0.6)):
        h = s * float(rng.uniform(0.7, 1.2))
        b.box_between((x, y, 0.0), (x + s, y + s * 0.8, h), BOOKS, label="box")
    b.end()
    b.begin("on_benches")
    for x in (4.3, 5.1, 6.4, 7.0):
        b.box_between(
            (x, 7.4, 0.9),
            (x + 0.35, 7.8, 0.9 + float(rng.uniform(0.15, 0.45))),
            BOOKS,
            label="equipment",
        )
    b.cylinder((0.4, 5.6, 1.05), 0.12, 0.15, METAL, label="bucket")
    b.end()
    b.begin("pillar")
    b.cylinder((5.0, 3.0, 1.5), 0.15, 1.5, CONCRETE, label="pillar")
    b.end()
    b.begin("bin")
    b.cylinder((2.2, 6.5, 0.3), 0.2, 0.3, METAL, label="bin")
    b.end()
    office_chair(b, "chair_1", 3.6, 2.3, math.radians(90))
    office_chair(b, "chair_2", 5.5, 6.6, math.radians(-80))
    lights = [
        (2.0, 2.0, 2.9, 0.6),
        (6.0, 2.0, 2.9, 0.6),
        (2.0, 6.0, 2.9, 0.6),
        (6.0, 6.0, 2.9, 0.6),
    ]
    return b.build(lights, ambient=0.35, name="lab", bounds=LAB_BOUNDS)


def lab_poses() -> list[np.ndarray]:
    """59 level poses 0.75 m high: 14 grid vertices (50 cm apart) × forward, diagonal, sideways and
    backward headings, plus three more at the centre."""
    poses = []
    headings = (0.0, 45.0, 90.0, 180.0)
    for y in (3.5, 4.5):
        for x in (2.5, 3.0, 3.5, 4.0, 4.5, 5.5, 6.0):
            for h in headings:
                poses.append(geometry.rig_pose(x, y, 0.75, math.radians(90.0 + h)))
    for h in (-45.0, -90.0, -135.0):
        poses.append(geometry.rig_pose(4.0, 4.0, 0.75, math.radians(90.0 + h)))
    assert len(poses) == 59
    return poses
