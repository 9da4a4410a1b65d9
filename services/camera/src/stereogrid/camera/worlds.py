"""The report's two scenes, built from primitives: the 6 × 6 × 2 m office and the 8 × 8 m lab,
with their rig poses, and a multi-room floor of a building (50 × 30 × 3 m) with routes for one
and two robots. World: x east, y north, z up; the office's region of interest is
[0, 6] × [0, 6] × [0, 2] m, the lab's [0, 8] × [0, 8] × [0, 2] m, the floor's
[0, 50] × [0, 30] × [0, 3] m.
"""

from __future__ import annotations

import itertools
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


# ----------------------------------------------------------------------- the floor

# A floor of a building, 50 x 30 m, ceiling at 2.9 m: a 4 m corridor along x (y 13-17) with five
# rooms south of it and four north, every room with a door onto the corridor and the south rooms
# with doors between them; furniture, boxes and posters differ from room to room, so that no two
# rooms look alike (the merge search must not confuse them). Walls are 10 cm thick, plastered
# with a visible texture (CONCRETE), so stereo sees them; rooms are carpeted (the office's weak
# carpet), the corridor tiled. The layout is fixed; the seed changes the textures and what stands
# on the shelves, as in the office.
FLOOR_BOUNDS = np.array([[0.0, 0.0, 0.0], [50.0, 30.0, 3.0]])
FLOOR_CEILING = 2.9
FLOOR_CORRIDOR = (13.0, 17.0)  # y extent of the corridor
FLOOR_DOOR_H = 2.1
FLOOR_DOOR_W = 1.6
# Rooms and doorways, irregular so that no shift along the corridor lines them up again (a
# building's regular bays make a map alias with itself; these do not): the x edges of the rooms
# south and north of the corridor, the x at which each room's corridor doorway starts, and the y
# at which the doorway in each wall between two south rooms starts.
FLOOR_SOUTH_EDGES = (0.0, 8.5, 19.0, 28.0, 40.5, 50.0)
FLOOR_NORTH_EDGES = (0.0, 11.0, 24.5, 34.0, 50.0)
FLOOR_SOUTH_DOORS = (3.1, 12.3, 24.6, 31.0, 46.2)
FLOOR_NORTH_DOORS = (6.3, 15.2, 29.8, 36.9)
FLOOR_SIDE_DOORS = (5.2, 2.4, 8.1, 4.0)
FLOOR_WALL = CONCRETE


def _wall(b: SceneBuilder, axis: int, line: float, a0: float, a1: float, doors=(), label="wall"):
    """A wall 10 cm thick centred on x = line (axis 0) or y = line (axis 1), from a0 to a1 along
    the other axis, floor to ceiling, with doorways (start, end) and a lintel over each."""
    T = 0.05
    top = FLOOR_CEILING

    def box(s0, s1, z0, z1):
        if axis == 0:
            b.box_between((line - T, s0, z0), (line + T, s1, z1), FLOOR_WALL, label=label)
        else:
            b.box_between((s0, line - T, z0), (s1, line + T, z1), FLOOR_WALL, label=label)

    cur = a0
    for d0, d1 in sorted(doors):
        if d0 > cur:
            box(cur, d0, 0.0, top)
        box(d0, d1, FLOOR_DOOR_H, top)
        cur = d1
    if a1 > cur:
        box(cur, a1, 0.0, top)


def _poster(b: SceneBuilder, axis: int, line: float, side: float, s0, s1, z0, z1):
    """A poster 1 cm proud of the wall face at line, on the side of sign `side`."""
    f = line + side * 0.05
    if axis == 0:
        lo, hi = (min(f, f + side * 0.01), s0, z0), (max(f, f + side * 0.01), s1, z1)
    else:
        lo, hi = (s0, min(f, f + side * 0.01), z0), (s1, max(f, f + side * 0.01), z1)
    b.box_between(lo, hi, POSTER, label="poster")


def _floor_room(
    b: SceneBuilder, name: str, x0, y0, x1, y1, k: int, seed: int, south: bool, door_x: float
):
    """Furniture of one room; k (the room's number) places it, so every room differs."""
    rng = np.random.default_rng(1000 + k)
    w = x1 - x0
    # the back wall is the one away from the corridor; cabinets stand with their back to a wall
    # at y1 (front facing -y), so in south rooms they go against the corridor wall's south face
    # and in north rooms against the outer north wall
    wall_y = y1 - 0.05 if south else y1
    cx = x0 + 0.6 + float(rng.uniform(0, 1.0))
    if abs(cx - door_x) < 2.2 or abs(cx + 1.0 - door_x) < 2.2:
        cx = door_x + 2.4 if door_x + 3.6 < x1 else door_x - 3.4
    cabinet(b, f"{name}_cabinet", cx, wall_y - 0.5, cx + 1.0, wall_y, 1.7 + 0.1 * (k % 3),
            open_door=bool(k % 2), shelves=(0.45, 0.9) if k % 2 else (), coat=k % 4 == 1,
            seed=seed + 17 * k)  # fmt: skip
    # tables: one to three, sizes and places from the room's number
    for t in range(1 + k % 3):
        tx = x0 + 1.2 + float(rng.uniform(0, w - 3.5))
        ty = y0 + 1.5 + float(rng.uniform(0, (y1 - y0) - 5.0))
        tw, td = float(rng.uniform(0.8, 1.8)), float(rng.uniform(0.6, 1.0))
        th = float(rng.uniform(0.72, 1.05))
        table(b, f"{name}_table{t}", tx, ty, tx + tw, ty + td, th)
        office_chair(b, f"{name}_chair{t}", tx + tw / 2, ty - 0.55,
                     float(rng.uniform(-math.pi, math.pi)))  # fmt: skip
        b.begin(f"{name}_on_table{t}")
        bx = tx + float(rng.uniform(0.05, tw - 0.4))
        b.box_between((bx, ty + 0.1, th), (bx + 0.3, ty + 0.35, th + float(rng.uniform(0.1, 0.3))),
                      BOOKS, label="box")  # fmt: skip
        b.end()
    # boxes on the floor along the back wall, a stack in one corner
    b.begin(f"{name}_boxes")
    back = y0 + 0.1 if south else y1 - 0.1
    for _ in range(2 + k % 3):
        s = float(rng.uniform(0.35, 0.7))
        bx = x0 + 0.3 + float(rng.uniform(0, w - 1.2))
        by0 = back if south else back - s
        h = s * float(rng.uniform(0.6, 1.3))
        b.box_between((bx, by0, 0.0), (bx + s, by0 + s * 0.9, h), BOOKS, label="box")
    b.end()
    if k % 3 == 0:
        b.begin(f"{name}_pillar")
        px = x0 + w * float(rng.uniform(0.35, 0.65))
        py = (y0 + y1) / 2 + float(rng.uniform(-1.5, 1.5))
        b.cylinder((px, py, FLOOR_CEILING / 2), 0.2, FLOOR_CEILING / 2, CONCRETE, label="pillar")
        b.end()
    if k % 2 == 0:
        b.begin(f"{name}_bin")
        b.cylinder((x1 - 0.6, y0 + 0.6, 0.3), 0.2 + 0.03 * (k % 4), 0.3, METAL, label="bin")
        b.end()


def floor(seed: int = 0) -> Scene:
    """The multi-room floor (FLOOR_BOUNDS): see the constants above."""
    b = SceneBuilder(seed)
    X, Y = FLOOR_BOUNDS[1, 0], FLOOR_BOUNDS[1, 1]
    c0, c1 = FLOOR_CORRIDOR
    b.begin("floor")
    b.box_between((-0.1, -0.1, -0.1), (X + 0.1, c0, 0.0), CARPET, label="floor/south")
    b.box_between((-0.1, c0, -0.1), (X + 0.1, c1, 0.0), TILES, label="floor/corridor")
    b.box_between((-0.1, c1, -0.1), (X + 0.1, Y + 0.1, 0.0), CARPET, label="floor/north")
    b.begin("ceiling")
    b.box_between((-0.1, -0.1, FLOOR_CEILING), (X + 0.1, Y + 0.1, FLOOR_CEILING + 0.1), CEILING,
                  label="ceiling")  # fmt: skip
    # outer walls, outside the region of interest as in the office
    b.begin("walls_outer")
    b.box_between((-0.1, -0.1, 0.0), (0.0, Y + 0.1, FLOOR_CEILING), FLOOR_WALL, label="wall/west")
    b.box_between((X, -0.1, 0.0), (X + 0.1, Y + 0.1, FLOOR_CEILING), FLOOR_WALL, label="wall/east")
    b.box_between((0.0, -0.1, 0.0), (X, 0.0, FLOOR_CEILING), FLOOR_WALL, label="wall/south")
    b.box_between((0.0, Y, 0.0), (X, Y + 0.1, FLOOR_CEILING), FLOOR_WALL, label="wall/north")
    # the corridor's walls with their doorways, one group per room's stretch (render culling)
    S, N = FLOOR_SOUTH_EDGES, FLOOR_NORTH_EDGES
    for k, xa in enumerate(FLOOR_SOUTH_DOORS):
        b.begin(f"walls_south_{k}")
        _wall(b, 1, c0, S[k], S[k + 1], [(xa, xa + FLOOR_DOOR_W)], "wall/corridor")
        if k:
            ya = FLOOR_SIDE_DOORS[k - 1]
            _wall(b, 0, S[k], 0.0, c0 - 0.05, [(ya, ya + FLOOR_DOOR_W)], "wall/room")
    for k, xa in enumerate(FLOOR_NORTH_DOORS):
        b.begin(f"walls_north_{k}")
        _wall(b, 1, c1, N[k], N[k + 1], [(xa, xa + FLOOR_DOOR_W)], "wall/corridor")
        if k:
            _wall(b, 0, N[k], c1 + 0.05, Y, (), "wall/room")
    b.end()
    # posters: along the corridor (both faces, irregularly spaced) and in the rooms
    b.begin("posters_corridor")
    prng = np.random.default_rng(77)
    for line, side, doors in ((c0, 1.0, FLOOR_SOUTH_DOORS), (c1, -1.0, FLOOR_NORTH_DOORS)):
        x = 1.0 + float(prng.uniform(0, 1.5))
        while x < X - 1.5:
            w = float(prng.uniform(0.5, 1.1))
            if not any(d - w - 0.2 < x < d + FLOOR_DOOR_W + 0.2 for d in doors):
                z0 = float(prng.uniform(0.8, 1.3))
                _poster(b, 1, line, side, x, x + w, z0, z0 + float(prng.uniform(0.5, 0.9)))
            x += w + float(prng.uniform(1.2, 4.0))
    b.end()
    for k in range(5):
        x0, x1 = S[k], S[k + 1]
        w = x1 - x0
        b.begin(f"posters_s{k}")
        _poster(b, 1, 0.05, 1.0, x0 + 0.1 * w * (1 + k), x0 + 0.1 * w * (1 + k) + 1.2, 1.0, 1.7)
        _poster(b, 1, c0, -1.0, x0 + 0.65 * w, x0 + 0.65 * w + 0.8 + 0.3 * (k % 3), 1.1,
                1.8 - 0.1 * k)  # fmt: skip
        b.end()
        _floor_room(b, f"s{k}", x0, 0.0, x1, c0, k, seed, True, FLOOR_SOUTH_DOORS[k])
    for k in range(4):
        x0, x1 = N[k], N[k + 1]
        w = x1 - x0
        b.begin(f"posters_n{k}")
        _poster(b, 1, Y - 0.05, -1.0, x0 + 0.15 * w * (1 + k), x0 + 0.15 * w * (1 + k) + 1.0,
                0.9, 1.6)  # fmt: skip
        _poster(b, 1, c1, 1.0, x0 + 0.7 * w, x0 + 0.7 * w + 1.0 + 0.4 * k, 1.0 + 0.1 * k, 1.7)
        b.end()
        _floor_room(b, f"n{k}", x0, c1, x1, Y, 5 + k, seed, False, FLOOR_NORTH_DOORS[k])
    lights = [(x, y, 2.8, 0.7) for x in np.arange(5.0, X, 10.0) for y in (6.5, 15.0, 23.5)]
    return b.build(lights, ambient=0.38, name="floor", bounds=FLOOR_BOUNDS)


# Routes through the floor: waypoints (x, y) the rig drives through, looking where it goes.
# "long": one robot from room s0 along the corridor, into room n1 and out, on into room s3 and
# through its side door into s2 (about 75 m). "robot1" and "robot2": two robots whose routes share
# the corridor between x = 11 and 30.6 m and room n2, robot1 from the corridor's west end east
# into n2, robot2 from room s2 out, west along the corridor, back east and into n2.
FLOOR_ROUTES = {
    "long": ((3.9, 4.0), (3.9, 15.0), (16.0, 15.0), (16.0, 23.0), (16.0, 15.0), (31.8, 15.0),
             (31.8, 8.9), (25.0, 8.9), (25.0, 4.0)),
    "robot1": ((6.0, 15.0), (30.6, 15.0), (30.6, 23.0)),
    "robot2": ((25.4, 5.0), (25.4, 15.0), (11.0, 15.0), (30.6, 15.3), (30.6, 21.0)),
}  # fmt: skip
FLOOR_STEP_M = 0.5  # distance between poses along a leg
FLOOR_TURN_DEG = 20.0  # largest heading change between poses (turns are made in place)


def floor_route(
    name: str = "long", seed: int = 0, step_m: float = FLOOR_STEP_M
) -> list[np.ndarray]:
    """The rig poses (z = 0; the source sets the height) of a route of FLOOR_ROUTES. The seed
    moves where the robot starts and the whole route a little: the first 0-3 poses are left out,
    and the route is shifted by up to 0.25 m and turned by up to 1 degree about its middle, so
    two robots' relative start pose differs from seed to seed."""
    if name not in FLOOR_ROUTES:
        raise ValueError(f"floor route {name!r} is unknown (known: {', '.join(FLOOR_ROUTES)})")
    if not (math.isfinite(step_m) and 0.05 <= step_m <= 5.0):
        raise ValueError(f"floor route step must lie in [0.05, 5] m, got {step_m!r}")
    pts = np.asarray(FLOOR_ROUTES[name], dtype=np.float64)
    poses: list[tuple[float, float, float]] = []
    turn = math.radians(FLOOR_TURN_DEG)
    for a, b in itertools.pairwise(pts):
        d = b - a
        length = float(np.hypot(*d))
        yaw = math.atan2(d[1], d[0])
        if poses:  # turn in place from the last heading
            last = poses[-1][2]
            dy = (yaw - last + math.pi) % (2 * math.pi) - math.pi
            n = math.ceil(abs(dy) / turn - 1e-9)
            for i in range(1, n):
                poses.append((poses[-1][0], poses[-1][1], last + dy * i / n))
        n = max(1, round(length / step_m))
        start = 1 if poses else 0
        for i in range(start, n + 1):
            p = a + d * (i / n)
            poses.append((float(p[0]), float(p[1]), yaw))
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 5, sum(map(ord, name))])
    skip = int(rng.integers(0, 4))
    shift = rng.uniform(-0.25, 0.25, 2)
    rot = math.radians(float(rng.uniform(-1.0, 1.0)))
    xy = np.array([(x, y) for x, y, _ in poses])
    mid = xy.mean(axis=0)
    c, s = math.cos(rot), math.sin(rot)
    out = []
    for x, y, yaw in poses[skip:]:
        q = mid + np.array([[c, -s], [s, c]]) @ (np.array([x, y]) - mid) + shift
        out.append(geometry.rig_pose(float(q[0]), float(q[1]), 0.0, yaw + rot))
    return out
