"""flatfish trace figures, like the report's figures 2-5 (drawn with OpenCV, no plotting library):

A  the spot image
B  where the spot operator is positive, with the linked grid; small X: the arbitrary centre
   (the centre spot), large X: the optimum optical axis
C  pixel radius against spot radius about the arbitrary centre
D  the same about the optimum, with the fitted radial polynomial
E  the spot image rectified by the calibration, with the ideal grid overlaid
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stereogrid.calibrate.flatfish import FlatfishCamera


def _bgr(grey: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.clip(grey, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def _cross(img, p, size, colour, thickness=1):
    x, y = round(p[0]), round(p[1])
    cv2.line(img, (x - size, y - size), (x + size, y + size), colour, thickness, cv2.LINE_AA)
    cv2.line(img, (x - size, y + size), (x + size, y - size), colour, thickness, cv2.LINE_AA)


def spotness_figure(ff: FlatfishCamera) -> np.ndarray:
    """B: positive spotness (light) on dark, the linked grid, the two centres."""
    s = ff.spotness.score
    pos = np.clip(s, 0, None)
    top = float(np.percentile(pos[pos > 0], 99)) if (pos > 0).any() else 1.0
    img = _bgr(60 + 195 * np.clip(pos / max(top, 1e-9), 0, 1) * (s > 0))
    img[s <= 0] = (0, 0, 0)
    where = {tuple(c): p for c, p in zip(ff.grid.coords[1:], ff.grid.px[1:], strict=True)}
    for c, p in where.items():
        for d in ((1.0, 0.0), (0.0, 1.0)):
            q = where.get((c[0] + d[0], c[1] + d[1]))
            if q is not None:
                cv2.line(
                    img,
                    (round(p[0]), round(p[1])),
                    (round(q[0]), round(q[1])),
                    (0, 200, 255),
                    1,
                    cv2.LINE_AA,
                )
    c0 = ff.grid.px[0]
    cv2.circle(img, (round(c0[0]), round(c0[1])), 6, (0, 255, 0), 1, cv2.LINE_AA)
    _cross(img, c0, 4, (255, 80, 80), 1)
    _cross(img, ff.fit.axis, 12, (80, 80, 255), 2)
    return img


def scatter_figure(rho, R, rms, title: str, curve=None, size=(480, 360)) -> np.ndarray:
    """C / D: pixel radius (y) against spot radius (x)."""
    W, H = size
    img = np.full((H, W, 3), 255, np.uint8)
    m = 40
    xr = max(float(np.max(rho)), 1e-6) * 1.05
    yr = max(float(np.max(R)), 1e-6) * 1.05

    def to(x, y):
        return int(m + (W - 2 * m) * x / xr), int(H - m - (H - 2 * m) * y / yr)

    cv2.line(img, to(0, 0), to(xr, 0), (0, 0, 0), 1)
    cv2.line(img, to(0, 0), to(0, yr), (0, 0, 0), 1)
    for x, y in zip(rho, R, strict=True):
        cv2.circle(img, to(x, y), 1, (40, 40, 200), -1)
    if curve is not None:
        xs = np.linspace(0, float(np.max(rho)), 200)
        ys = curve(xs)
        pts = np.array([to(x, y) for x, y in zip(xs, ys, strict=True)], np.int32)
        cv2.polylines(img, [pts], False, (0, 150, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (m, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(
        img, f"rms {rms:.3f} px", (m, 36), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
    )
    cv2.putText(
        img,
        "spot radius (spacings)",
        (W - 200, H - 10),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.4,
        (0, 0, 0),
        1,
    )
    cv2.putText(img, "pixel radius", (m + 6, m + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return img


def rectified_figure(ff: FlatfishCamera, rectified: np.ndarray) -> np.ndarray:
    """E: the rectified spot image with the ideal grid (spot centres on its crossings)."""
    img = _bgr(rectified)
    rect = ff.rectified
    k = rect.fx * ff.spacing_m / ff.distance_m
    H, W = rectified.shape[:2]
    # grid lines through the ideal spot centres (half-integer spot coordinates)
    x0 = rect.cx + k * (0.5 - ff.aim[0])
    y0 = rect.cy + k * (0.5 - ff.aim[1])
    n = int(max(W, H) / max(k, 1e-6)) + 2
    for i in range(-n, n + 1):
        x = x0 + i * k
        y = y0 + i * k
        if 0 <= x < W:
            cv2.line(img, (round(x), 0), (round(x), H - 1), (0, 170, 0), 1)
        if 0 <= y < H:
            cv2.line(img, (0, round(y)), (W - 1, round(y)), (0, 170, 0), 1)
    _cross(img, (rect.cx, rect.cy), 8, (80, 80, 255), 1)
    return img


def figures(ff: FlatfishCamera, image: np.ndarray, rectified: np.ndarray) -> dict[str, np.ndarray]:
    r_rho, r_R, r_rms = ff.random_scatter
    o_rho, o_R, o_rms = ff.optimum_scatter
    return {
        "a_image": _bgr(np.asarray(image)),
        "b_spotness_grid": spotness_figure(ff),
        "c_scatter_random_centre": scatter_figure(r_rho, r_R, r_rms, "C: about the centre spot"),
        "d_scatter_optimum": scatter_figure(
            o_rho, o_R, o_rms, "D: about the optical axis", ff.fit.radius_px
        ),
        "e_rectified_grid": rectified_figure(ff, rectified),
    }


def write_pngs(figs: dict[str, np.ndarray], folder: str | Path, prefix: str = "") -> list[Path]:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, img in figs.items():
        p = folder / f"{prefix}{name}.png"
        cv2.imwrite(str(p), img)
        out.append(p)
    return out


def log_rerun(rec, figs: dict[str, np.ndarray], ff: FlatfishCamera, which: str = "left") -> None:
    """The figures and the scatter points into a rerun recording (None: nothing)."""
    if rec is None:
        return
    import rerun as rr

    for name, img in figs.items():
        rec.log(
            f"world/rig/{which}/calibration/{name}",
            rr.Image(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)),
            static=True,
        )
    for name, (rho, R, _) in (
        ("scatter_random_centre", ff.random_scatter),
        ("scatter_optimum", ff.optimum_scatter),
    ):
        rec.log(
            f"calibration/{which}/{name}",
            rr.Points2D(np.stack([rho, -R], axis=1), radii=0.05),
            static=True,
        )
    rec.log(f"stats/calibrate/{which}_scatter_rms_px", rr.Scalars(float(ff.fit.scatter_rms_px)))
