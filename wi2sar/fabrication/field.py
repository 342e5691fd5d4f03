"""The two smooth half-fields of a graded sheet gyroid, sampled on a grid slab by slab (millimetres).

The sheet ``|g| <= t(r)`` has a kink at g = 0 that marching cubes samples away (thin walls vanish while the
mesh still looks watertight; ../shared/notes/fabrication.md). We therefore sample the two smooth fields
``f_A = t(r) - g`` and ``f_B = t(r) + g`` (sheet = {f_A > 0} and {f_B > 0}), each clipped to negative
beyond a clip sphere/box (the real boundary is made later by exact booleans) and with near-zeros nudged
so marching cubes never emits coincident vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUDGE = 1e-3  # |f| below this is pushed to +-NUDGE (f ~ O(1)): moves the surface by < 0.002 mm


@dataclass(frozen=True)
class Grid:
    """Cubic grid: point i on each axis at ``origin_mm + i * h_mm``, i in [0, n)."""

    h_mm: float
    n: int
    origin_mm: float

    def axis(self, lo: int = 0, hi: int | None = None) -> np.ndarray:
        hi = self.n if hi is None else hi
        return self.origin_mm + self.h_mm * np.arange(lo, hi, dtype=np.float64)


def centred_grid(half_width_mm: float, h_mm: float) -> Grid:
    """Grid covering [-w, w]^3 with an even point count (the centre is not a grid point)."""
    n = int(np.ceil(2 * half_width_mm / h_mm)) + 1
    n += n % 2
    return Grid(h_mm, n, -0.5 * (n - 1) * h_mm)


@dataclass(frozen=True)
class Thickness:
    """Level-set half-thickness t as a function of radius: table t (K,) at radii r_mm (K,), increasing r."""

    r_mm: np.ndarray
    t: np.ndarray

    def __call__(self, r_mm: np.ndarray) -> np.ndarray:
        return np.interp(r_mm, self.r_mm, self.t)

    def slope(self, r_mm: np.ndarray) -> np.ndarray:
        """dt/dr (1/mm), piecewise constant between table radii."""
        d = np.diff(self.t) / np.diff(self.r_mm)
        i = np.clip(np.searchsorted(self.r_mm, r_mm) - 1, 0, d.size - 1)
        return d[i]


def uniform_thickness(t: float) -> Thickness:
    return Thickness(np.array([0.0, 1e9]), np.array([t, t]))


@dataclass(frozen=True)
class Clip:
    """Where the field is forced negative: beyond ``radius_mm`` (sphere) or outside a cube of half-size
    ``radius_mm`` centred at ``centre_mm`` (box, Chebyshev distance)."""

    kind: str  # "sphere" | "box"
    radius_mm: float
    centre_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


def half_field(x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray, thickness: Thickness, k_per_mm: float,
               sign: int, clip: Clip) -> np.ndarray:
    """f = t(r) - sign * g on the grid x (X,), y (Y,), z (Z,) mm -> float32 (X, Y, Z), clipped and nudged."""
    sx, cx = np.sin(k_per_mm * x_mm), np.cos(k_per_mm * x_mm)
    sy, cy = np.sin(k_per_mm * y_mm), np.cos(k_per_mm * y_mm)
    sz, cz = np.sin(k_per_mm * z_mm), np.cos(k_per_mm * z_mm)
    g = (sx[:, None, None] * cy[None, :, None]).astype(np.float32)
    g = g + (sy[:, None] * cz[None, :]).astype(np.float32)[None, :, :]
    g += (cx[:, None] * sz[None, :]).astype(np.float32)[:, None, :]
    r2 = (x_mm[:, None, None] ** 2 + y_mm[None, :, None] ** 2).astype(np.float32) + (z_mm**2).astype(np.float32)
    r = np.sqrt(r2, out=r2)
    f = thickness(r.ravel()).astype(np.float32).reshape(r.shape)
    f -= np.float32(sign) * g
    del g
    cx0, cy0, cz0 = clip.centre_mm
    if clip.kind == "sphere":
        dist = r
    else:
        ax = np.abs(x_mm - cx0)[:, None, None]
        ay = np.abs(y_mm - cy0)[None, :, None]
        dist = np.maximum(np.maximum(ax, ay), np.abs(z_mm - cz0)[None, None, :]).astype(np.float32)
        dist = np.broadcast_to(dist, f.shape)
    np.minimum(f, np.float32(k_per_mm) * (np.float32(clip.radius_mm) - dist), out=f)
    small = np.abs(f) < NUDGE
    f[small] = np.where(f[small] < 0, -NUDGE, NUDGE)
    return f


def field_value_grad(p_mm: np.ndarray, thickness: Thickness, k_per_mm: float, sign: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Unclipped f = t(r) - sign g and its gradient (1/mm) at points (P, 3) mm -> (P,), (P, 3)."""
    q = k_per_mm * p_mm
    r = np.linalg.norm(p_mm, axis=1)
    s, c = np.sin(q), np.cos(q)  # one set of sines for g and its gradient
    sx, sy, sz, cx, cy, cz = s[:, 0], s[:, 1], s[:, 2], c[:, 0], c[:, 1], c[:, 2]
    f = thickness(r) - sign * (sx * cy + sy * cz + sz * cx)
    grad = (-sign * k_per_mm) * np.stack([cx * cy - sz * sx, cy * cz - sx * sy, cz * cx - sy * sz], axis=1)
    grad += (thickness.slope(r) / np.maximum(r, 1e-9))[:, None] * p_mm
    return f, grad


def newton_snap(p_mm: np.ndarray, thickness: Thickness, k_per_mm: float, sign: int, max_step_mm: float,
                iterations: int = 3) -> np.ndarray:
    """Move points (P, 3) onto f = 0 along the analytic gradient (each step clipped to max_step_mm)."""
    p = p_mm.astype(np.float64)
    for _ in range(iterations):
        f, grad = field_value_grad(p, thickness, k_per_mm, sign)
        step = (f / np.maximum((grad * grad).sum(1), 1e-12))[:, None] * grad
        norm = np.linalg.norm(step, axis=1, keepdims=True)
        p -= step * np.minimum(1.0, max_step_mm / np.maximum(norm, 1e-12))
    return p
