"""Camera models: pinhole, radial-tangential, Kannala-Brandt (equidistant) fisheye, flatfish radial.

Pixel centres are at integer coordinates (OpenCV): pixel (u, v) covers [u-0.5, u+0.5].
Every model projects camera-frame points (x right, y down, z forward) to pixels and unprojects
pixels back to unit rays. Pure numpy.

Models (one name each; `model_name` maps the other spellings files and messages use) and their
`params`:

- ``pinhole``: none.
- ``radtan``: k1, k2, p1, p2[, k3[, k4, k5, k6]] (OpenCV's plumb bob and its rational form,
  EuRoC's "radial-tangential"): radial factor (1 + k1 r^2 + k2 r^4 + k3 r^6) /
  (1 + k4 r^2 + k5 r^4 + k6 r^6).
- ``equidistant``: k1..k4, Kannala-Brandt / OpenCV fisheye:
  theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), pixel radius fx·theta_d.
- ``flatfish``: c1..cn, the flatfish radial polynomial: with r = fx·tan(theta) the ideal pinhole
  radius in pixels, the pixel radius is sum_i c_i r^i (c1 = 1 and the rest 0 is a pinhole);
  vertical offsets scale by fy/fx (the aspect) and the pattern is turned by `roll`.

A model's dict form (`to_dict` / `from_dict`) is what calibration and rig files store: angles in
radians as the model holds them, so a file reads back to the last bit.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field

import numpy as np

MODELS = ("pinhole", "radtan", "equidistant", "flatfish")

# Other spellings of the models, as files and messages name them (lower case, "-" read as "_").
_SPELLINGS = {
    "none": "pinhole",
    "radial_tangential": "radtan",
    "plumb_bob": "radtan",
    "kannala_brandt": "equidistant",
    "fisheye": "equidistant",
}

# How many params each model takes (the lengths allowed).
_PARAM_COUNTS = {
    "pinhole": (0,),
    "radtan": (4, 5, 8),
    "equidistant": (4,),
    "flatfish": tuple(range(1, 13)),
}


def model_name(spelling: str) -> str:
    """The model's one name for any spelling of it (``radial-tangential``, ``plumb_bob``,
    ``kannala_brandt``, ``fisheye``, ``none``, ...); ValueError for a model not known here."""
    key = str(spelling).strip().lower().replace("-", "_")
    name = _SPELLINGS.get(key, key)
    if name not in MODELS:
        known = ", ".join((*MODELS, *_SPELLINGS))
        raise ValueError(f"camera model {spelling!r} is unknown (known: {known})")
    return name


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "pinhole"
    params: tuple[float, ...] = ()
    skew: float = 0.0
    roll: float = 0.0  # flatfish only: rotation of pixel rows against the lens pattern, radians
    max_angle_rad: float = field(default=math.radians(89.0))  # rays beyond are not imaged

    def __post_init__(self):
        if self.model not in MODELS:
            hint = ""
            with contextlib.suppress(ValueError):
                hint = f"; it is spelled {model_name(self.model)!r} here"
            raise ValueError(
                f"camera model {self.model!r} is unknown (known: {', '.join(MODELS)}){hint}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size {self.width}×{self.height} is empty")
        vals = (self.fx, self.fy, self.cx, self.cy, *self.params)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("camera intrinsics and distortion parameters must be finite")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        counts = _PARAM_COUNTS[self.model]
        if len(self.params) not in counts:
            if len(counts) == 1:
                want = str(counts[0])
            elif counts == tuple(range(counts[0], counts[-1] + 1)):
                want = f"{counts[0]}..{counts[-1]}"
            else:
                want = ", ".join(map(str, counts[:-1])) + f" or {counts[-1]}"
            raise ValueError(f"{self.model} takes {want} parameters, got {len(self.params)}")
        object.__setattr__(self, "params", tuple(float(p) for p in self.params))

    # ------------------------------------------------------------------ basics
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view across the image width through the centre row."""
        u = np.array([[-0.5, self.cy], [self.width - 0.5, self.cy]])
        rays, ok = self.unproject(u)
        if not ok.all():
            return float("nan")
        a = [math.atan2(r[0], r[2]) for r in rays]
        return math.degrees(a[1] - a[0])

    def pixel_grid(self) -> np.ndarray:
        """(H, W, 2) float64 pixel-centre coordinates (u, v)."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height))
        return np.stack([u, v], axis=-1)

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays through every pixel centre: (H, W, 3) float64 and a (H, W) valid mask."""
        uv = self.pixel_grid().reshape(-1, 2)
        rays, ok = self.unproject(uv)
        return rays.reshape(self.height, self.width, 3), ok.reshape(self.height, self.width)

    # ------------------------------------------------------------------ projection
    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points (N, 3) → pixels (N, 2) and a mask of points the lens images."""
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        X, Y, Z = P[:, 0], P[:, 1], P[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.hypot(X, Y)
            theta = np.arctan2(rho, Z)
            ok = np.isfinite(theta) & (theta <= self.max_angle_rad) & (rho + np.abs(Z) > 0)
            if self.model in ("pinhole", "radtan", "flatfish"):
                ok &= Z > 0
            x = np.where(ok, X / np.where(Z > 0, Z, 1.0), 0.0)
            y = np.where(ok, Y / np.where(Z > 0, Z, 1.0), 0.0)
            if self.model == "pinhole":
                xd, yd = x, y
                u = self.fx * xd + self.skew * yd + self.cx
                v = self.fy * yd + self.cy
            elif self.model == "radtan":
                xd, yd = _distort_radtan(self.params, x, y)
                u = self.fx * xd + self.skew * yd + self.cx
                v = self.fy * yd + self.cy
            elif self.model == "equidistant":
                k1, k2, k3, k4 = self.params
                t2 = theta * theta
                theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
                scale = np.where(
                    rho > 1e-12,
                    theta_d / np.where(rho > 1e-12, rho, 1.0),
                    1.0 / np.where(Z > 0, Z, 1.0),
                )
                xd, yd = X * scale, Y * scale
                u = self.fx * xd + self.skew * yd + self.cx
                v = self.fy * yd + self.cy
            else:  # flatfish
                c, s = math.cos(self.roll), math.sin(self.roll)
                xr, yr = c * x - s * y, s * x + c * y
                r = self.fx * np.hypot(xr, yr)
                rp = _poly(self.params, r)
                scale = np.where(r > 1e-12, rp / np.where(r > 1e-12, r, 1.0), 1.0)
                du, dv = self.fx * xr * scale, self.fx * yr * scale
                # back to pixel axes, vertical spacing scaled by the aspect
                u = self.cx + c * du + s * dv
                v = self.cy + (self.fy / self.fx) * (-s * du + c * dv)
        uv = np.stack([u, v], axis=-1)
        ok &= np.isfinite(uv).all(axis=1)
        return np.where(ok[:, None], uv, np.nan), ok

    def unproject(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) → unit rays (N, 3) in the camera frame, and a mask of pixels with a ray."""
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        yd = (uv[:, 1] - self.cy) / self.fy
        xd = (uv[:, 0] - self.cx - self.skew * yd) / self.fx
        ok = np.isfinite(xd) & np.isfinite(yd)
        if self.model == "pinhole":
            x, y, z = xd, yd, np.ones_like(xd)
        elif self.model == "radtan":
            x, y = _undistort_radtan(self.params, xd, yd)
            z = np.ones_like(x)
            # check the round trip: strong distortion folds back beyond some radius
            back = _distort_radtan(self.params, x, y)
            ok &= (np.abs(back[0] - xd) < 1e-6) & (np.abs(back[1] - yd) < 1e-6)
        elif self.model == "equidistant":
            theta_d = np.hypot(xd, yd)
            theta = _solve_kb(self.params, theta_d)
            ok &= np.isfinite(theta) & (theta <= self.max_angle_rad)
            scale = np.where(
                theta_d > 1e-12, np.sin(theta) / np.where(theta_d > 1e-12, theta_d, 1), 1.0
            )
            x, y, z = xd * scale, yd * scale, np.cos(theta)
            x = np.where(theta_d > 1e-12, x, xd)
            y = np.where(theta_d > 1e-12, y, yd)
            z = np.where(theta_d > 1e-12, z, 1.0)
        else:  # flatfish
            c, s = math.cos(self.roll), math.sin(self.roll)
            du = uv[:, 0] - self.cx
            dv = (uv[:, 1] - self.cy) * (self.fx / self.fy)
            # pixel axes → lens pattern axes
            pu, pv = c * du - s * dv, s * du + c * dv
            rp = np.hypot(pu, pv)
            r = _solve_poly(self.params, rp)
            ok &= np.isfinite(r)
            scale = np.where(rp > 1e-12, r / np.where(rp > 1e-12, rp, 1.0), 1.0) / self.fx
            xr, yr = pu * scale, pv * scale
            # pattern axes → camera axes (inverse of the roll in project)
            x, y = c * xr + s * yr, -s * xr + c * yr
            z = np.ones_like(x)
            ok &= np.arctan(np.hypot(x, y)) <= self.max_angle_rad
        rays = np.stack([x, y, z], axis=-1)
        n = np.linalg.norm(rays, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            rays = rays / n
        ok &= np.isfinite(rays).all(axis=1)
        rays[~ok] = np.nan
        return rays, ok

    def scaled(self, factor: float) -> CameraModel:
        """The same lens imaged at factor × the resolution (pixel centres stay consistent)."""
        if self.model == "flatfish":
            # pixel radius scales by factor at the same ideal radius·factor: c_i' = c_i factor^(1-i)
            params = tuple(c * factor ** (1 - (i + 1)) for i, c in enumerate(self.params))
        else:
            params = self.params
        return CameraModel(
            width=max(1, round(self.width * factor)),
            height=max(1, round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            model=self.model,
            params=params,
            skew=self.skew * factor,
            roll=self.roll,
            max_angle_rad=self.max_angle_rad,
        )

    # ------------------------------------------------------------------ file form
    def to_dict(self) -> dict:
        """The model as plain numbers (what calibration and rig files store)."""
        return {
            "model": self.model,
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "skew": float(self.skew),
            "params": [float(v) for v in self.params],
            "roll_rad": float(self.roll),
            "max_angle_rad": float(self.max_angle_rad),
        }

    @staticmethod
    def from_dict(d: dict, where: str = "camera") -> CameraModel:
        """The model of `to_dict`'s form (any spelling of the model name; files written before
        radians were kept: roll_deg, max_angle_deg, and roll in radians). ValueError names where."""
        try:
            if not isinstance(d, dict):
                raise TypeError(f"expected a table of fields, got {type(d).__name__}")
            return CameraModel(
                int(d["width"]),
                int(d["height"]),
                float(d["fx"]),
                float(d["fy"]),
                float(d["cx"]),
                float(d["cy"]),
                model_name(d.get("model", "pinhole")),
                tuple(float(v) for v in d.get("params", ())),
                skew=float(d.get("skew", 0.0)),
                roll=_angle(d, "roll", 0.0),
                max_angle_rad=_angle(d, "max_angle", 89.0),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"{where}: camera is malformed ({type(exc).__name__}: {exc})"
            ) from None


def _angle(d: dict, name: str, default_deg: float) -> float:
    """An angle stored as name_rad (or as name: radians), or as name_deg by older files."""
    for key in (f"{name}_rad", name):
        if key in d:
            return float(d[key])
    return math.radians(float(d.get(f"{name}_deg", default_deg)))


def pinhole(width: int, height: int, hfov_deg: float) -> CameraModel:
    """An ideal centred pinhole camera with the given horizontal field of view."""
    if not 1.0 < hfov_deg < 179.0:
        raise ValueError(f"pinhole field of view must be between 1 and 179 degrees, got {hfov_deg}")
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return CameraModel(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def fisheye(
    width: int, height: int, hfov_deg: float, kind: str = "equidistant", k=None
) -> CameraModel:
    """A synthetic fisheye lens spanning hfov_deg across the image width (60 to 120 degrees).

    kind "equidistant": Kannala-Brandt with small k's (a real lens's shape); kind "polynomial":
    the flatfish radial polynomial in the ideal pinhole radius, fitted to compress the field.
    """
    if not 30.0 <= hfov_deg <= 150.0:
        raise ValueError(f"fisheye field of view must be 30..150 degrees, got {hfov_deg}")
    half = math.radians(hfov_deg) / 2.0
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    if kind == "equidistant":
        k = tuple(k) if k is not None else (-0.02, -0.006, 0.002, -0.001)
        theta_d = half * (1 + k[0] * half**2 + k[1] * half**4 + k[2] * half**6 + k[3] * half**8)
        f = (width / 2.0) / theta_d
        return CameraModel(
            width, height, f, f, cx, cy, "equidistant", k, max_angle_rad=math.radians(100)
        )
    if kind == "polynomial":
        # Ideal radius r = f tan(theta); ask the pixel radius to follow an equisolid-like curve
        # R(theta) = 2 f' sin(theta/2) and fit sum c_i r^i by least squares over the field.
        f = (width / 2.0) / (2.0 * math.sin(half / 2.0))
        thetas = np.linspace(0.0, min(half * 1.25, math.radians(80)), 200)
        r = f * np.tan(thetas)
        R = 2.0 * f * np.sin(thetas / 2.0)
        A = np.stack([r, r**2, r**3, r**4], axis=1)
        c, *_ = np.linalg.lstsq(A, R, rcond=None)
        return CameraModel(
            width,
            height,
            f,
            f,
            cx,
            cy,
            "flatfish",
            tuple(c),
            max_angle_rad=min(half * 1.25, math.radians(80)),
        )
    raise ValueError(f"fisheye kind {kind!r}: expected equidistant or polynomial")


# ---------------------------------------------------------------------- helpers


def _poly(c, r):
    out = np.zeros_like(r)
    for coef in reversed(c):
        out = (out + coef) * r
    return out


def _dpoly(c, r):
    out = np.zeros_like(r)
    for i in range(len(c) - 1, -1, -1):
        out = out * r + (i + 1) * c[i]
    return out


def _solve_poly(c, rp):
    """r with sum c_i r^i = rp (the monotonic branch from 0), NaN where none is found."""
    r = rp / c[0]
    for _ in range(30):
        f = _poly(c, r) - rp
        d = _dpoly(c, r)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = r - f / d
    bad = (
        ~np.isfinite(r)
        | (r < 0)
        | (np.abs(_poly(c, r) - rp) > 1e-6 * (1 + rp))
        | (_dpoly(c, r) <= 0)
    )
    return np.where(bad, np.nan, r)


def _solve_kb(k, theta_d):
    theta = theta_d.copy()
    k1, k2, k3, k4 = k
    for _ in range(30):
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        d = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = theta - f / d
    t2 = theta * theta
    f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
    d = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    bad = ~np.isfinite(theta) | (theta < 0) | (np.abs(f) > 1e-9) | (d <= 0)
    return np.where(bad, np.nan, theta)


def _distort_radtan(p, x, y):
    k1, k2, p1, p2 = p[:4]
    k3 = p[4] if len(p) > 4 else 0.0
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    if len(p) == 8:  # OpenCV's rational model
        k4, k5, k6 = p[5:8]
        radial = radial / (1 + k4 * r2 + k5 * r2 * r2 + k6 * r2 * r2 * r2)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def _undistort_radtan(p, xd, yd):
    x, y = xd.copy(), yd.copy()
    for _ in range(50):
        ex, ey = _distort_radtan(p, x, y)
        x = x + (xd - ex)
        y = y + (yd - ey)
    return x, y
