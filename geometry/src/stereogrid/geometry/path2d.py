"""Planar paths over (x, y, yaw): a start pose and segments (straight lines to a pose, or circular
arcs), sampled into poses so that no point of a robot moves more than `spacing` (at most one cell)
between two consecutive poses: n >= (distance + radius * |turn|) / spacing.

A line moves the robot's origin straight to the end pose, its heading turning evenly from the
start heading to the end heading by the shorter way (same position, other heading: a turn in
place). An arc turns by `turn_rad` over `length_m` of travel along a circle (length 0: a turn in
place; negative length: backwards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MAX_POSES = 2_000_000


@dataclass(frozen=True)
class Line:
    end: tuple[float, float, float]  # x, y, yaw


@dataclass(frozen=True)
class Arc:
    length_m: float
    turn_rad: float


@dataclass
class Path:
    start: tuple[float, float, float]
    segments: list = field(default_factory=list)

    def validate(self) -> None:
        if not _three_finite(self.start):
            raise ValueError(
                f"path start must be three finite numbers x, y, yaw, got {self.start!r}"
            )
        for n, seg in enumerate(self.segments):
            if isinstance(seg, Line):
                if not _three_finite(seg.end):
                    raise ValueError(f"segment {n}: line end must be three finite numbers")
            elif isinstance(seg, Arc):
                if not (math.isfinite(seg.length_m) and math.isfinite(seg.turn_rad)):
                    raise ValueError(f"segment {n}: arc length and turn must be finite")
            else:
                raise ValueError(f"segment {n} is a {type(seg).__name__}, not a Line or an Arc")

    @classmethod
    def through(cls, poses) -> Path:
        """Straight lines through a sequence of poses (N, 3)."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            raise ValueError("a path needs at least a start pose")
        return cls(tuple(p[0]), [Line(tuple(q)) for q in p[1:]])

    def length(self) -> float:
        """Metres travelled by the robot's origin (arcs by their length)."""
        ends, _ = sample_path(self, math.inf, 0.0)  # one pose per segment: its end
        total = 0.0
        for n, seg in enumerate(self.segments):
            if isinstance(seg, Line):
                total += math.hypot(*(ends[n + 1, :2] - ends[n, :2]))
            else:
                total += abs(seg.length_m)
        return total


def _three_finite(v) -> bool:
    try:
        x = [float(c) for c in v]
    except (TypeError, ValueError):
        return False
    return len(x) == 3 and all(math.isfinite(c) for c in x)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _room(total: int, k: int) -> None:
    if total + k > MAX_POSES:
        raise ValueError(f"path samples to more than {MAX_POSES} poses; split it")


def _count(dist: float, turn: float, radius: float, spacing: float) -> int:
    q = (abs(dist) + radius * abs(turn)) / spacing
    if not q < MAX_POSES:
        raise ValueError(f"path samples to more than {MAX_POSES} poses; split it")
    return max(math.ceil(q - 1e-12), 1)


def sample_path(path: Path, spacing: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(poses (N, 3), segment index of each pose (N,); -1 for the start pose)."""
    path.validate()
    if not (spacing > 0):
        raise ValueError(f"pose spacing must be positive, got {spacing!r}")
    if not (math.isfinite(radius) and radius >= 0):
        raise ValueError(f"robot radius must be >= 0, got {radius!r}")
    x, y, th = (float(v) for v in path.start)
    parts = [np.array([[x, y, th]])]
    seg_of = [np.array([-1])]
    total = 1
    for n, seg in enumerate(path.segments):
        if isinstance(seg, Line):
            ex, ey, eth = (float(v) for v in seg.end)
            dth = (eth - th + math.pi) % (2 * math.pi) - math.pi
            dist = math.hypot(ex - x, ey - y)
            k = _count(dist, dth, radius, spacing)
            _room(total, k)
            t = np.arange(1, k + 1) / k
            pts = np.stack([x + (ex - x) * t, y + (ey - y) * t, th + dth * t], axis=1)
            pts[-1] = (ex, ey, th + dth)
            x, y, th = ex, ey, th + dth
        else:
            L, tau = float(seg.length_m), float(seg.turn_rad)
            k = _count(L, tau, radius, spacing)
            _room(total, k)
            s = np.arange(1, k + 1) / k * L
            if abs(L) < 1e-12:
                ang = th + tau * np.arange(1, k + 1) / k
                pts = np.stack([np.full(k, x), np.full(k, y), ang], axis=1)
            else:
                kap = tau / L
                ang = th + kap * s
                if abs(kap) < 1e-9:
                    px = x + s * math.cos(th)
                    py = y + s * math.sin(th)
                else:
                    px = x + (np.sin(ang) - math.sin(th)) / kap
                    py = y - (np.cos(ang) - math.cos(th)) / kap
                pts = np.stack([px, py, ang], axis=1)
            x, y, th = (float(v) for v in pts[-1])
        total += len(pts)
        parts.append(pts)
        seg_of.append(np.full(len(pts), n))
    poses = np.concatenate(parts)
    poses[:, 2] = wrap(poses[:, 2])
    return np.ascontiguousarray(poses), np.concatenate(seg_of)


def path_length(poses: np.ndarray) -> float:
    p = np.asarray(poses)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum())
