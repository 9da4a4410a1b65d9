"""Forgetting in the camera service's moving-object sim (sim:office_moving: chair_2 rolls 1.2 m
west over the sequence). Rays come from the sim's ground-truth depth (every other pixel of a
160 x 120 rectified view, both cameras), thrown through the stereo sensor model: the robot
watches the office from one pose (13) with the chair at its start, then the chair is at its end.
"""

from __future__ import annotations

import numpy as np

from stereogrid import camera  # the camera service (a workspace member)
from stereogrid.grid import EvidenceGrid, Forgetting, GridSpec, SensorModel

SPEC = GridSpec((0.0, 0.0, 0.0), 0.05, (120, 120, 40))
POSE = 13  # a pose that sees the chair at both its start and its end


def view(src, scene, i):
    """(left origin, right origin, world points, disparities) of scene seen from pose i."""
    T_wl, T_wr = src.camera_poses(i)
    cam = src.rig.rectified_camera("left")
    z, _, _ = scene.render(T_wl, cam, shade=False)
    rays, ok = cam.pixel_rays()
    rays = rays.reshape((*z.shape, 3))
    good = np.isfinite(z) & (z > 0.3) & ok.reshape(z.shape)
    good[::2, :] = False
    good[:, ::2] = False
    pc = rays[good] * (z[good] / rays[good][:, 2])[:, None]
    pw = pc @ T_wl[:3, :3].T + T_wl[:3, 3]
    return T_wl[:3, 3], T_wr[:3, 3], pw, src.rig.fx * src.rig.baseline_m / z[good]


def test_office_moving_chair_vacated_cells_turn_free_static_stays():
    src = camera.open_source("sim:office_moving", width=160, height=120)
    before, after = src.scene_at(0), src.scene_at(len(src) - 1)
    model = SensorModel(focal_px=src.rig.fx, baseline_m=src.rig.baseline_m, window_px=7)
    v0, v1 = view(src, before, POSE), view(src, after, POSE)
    occ0, occ1 = before.occupied(SPEC), after.occupied(SPEC)
    static = occ0 & occ1
    # Cells the second view sees through (others cannot learn that the chair has gone).
    probe = EvidenceGrid(SPEC)
    probe.insert_stereo(v1[0], v1[1], v1[2], np.ones(len(v1[2])), v1[3], model, rays="fat")
    reached = probe.data < 0  # seen through (not inside a surface's range uncertainty)
    sensings_to_free = 4
    result = {}
    for name, f in (("live", Forgetting(enabled=True, per_sensing=0.3)), ("batch", Forgetting())):
        g = EvidenceGrid(SPEC, forgetting=f)
        for _ in range(8):
            lo, ro, p, d = v0
            g.insert_stereo(lo, ro, p, np.ones(len(p)), d, model, rays="fat")
        # The chair's cells the robot mapped, that the later view sees through.
        seen_chair = (g.classify() == 1) & occ0 & ~occ1 & reached
        assert seen_chair.sum() > 30
        freed = []
        for _ in range(sensings_to_free):
            lo, ro, p, d = v1
            g.insert_stereo(lo, ro, p, np.ones(len(p)), d, model, rays="fat")
            freed.append(float((g.classify()[seen_chair] == -1).mean()))
        c = g.classify()
        result[name] = {
            "freed": freed,
            "still_occupied": float((c[seen_chair] == 1).mean()),
            "static": float((c[static & (c != 0)] == 1).mean()),
            "new_place": float((c[occ1 & ~occ0] == 1).sum()),
        }
    live, batch = result["live"], result["batch"]
    # Vacated cells the robot saw are free within the configured number of sensings ...
    assert live["freed"][-1] > 0.9 and live["still_occupied"] < 0.05, result
    # ... where batch mapping (no forgetting) still holds many of them occupied.
    assert batch["still_occupied"] > 0.3 > live["still_occupied"], result
    # Static structure stays: observed static cells remain occupied, as in batch mapping.
    # (Forgetting trims re-observed static cells too, so a few fall below the threshold.)
    assert live["static"] > 0.75 and batch["static"] - live["static"] < 0.1, result
    # The chair shows at its new place sooner with forgetting.
    assert live["new_place"] > batch["new_place"], result
