"""Search grids over the hemisphere below the lens (el depression in [0, 90] deg), body/lens FRD axes.

A grid is (G, 3) unit vectors with z >= 0 (FRD z down = below the drone). Fibonacci grids are nearly
equal-area (every point covers the same solid angle); az-el grids match the authors' integer degrees.
"""

from __future__ import annotations

import numpy as np

from wi2sar.frames import dir_from_azel

GOLDEN = (1 + 5 ** 0.5) / 2


def fibonacci_hemisphere(spacing_deg: float) -> np.ndarray:
    """Nearly equal-area points on the lower hemisphere, mean spacing ~ ``spacing_deg``. -> (G, 3).

    G = 2 pi / spacing^2; includes points at the horizon band and near the nadir.
    """
    n = max(int(round(2 * np.pi / np.radians(spacing_deg) ** 2)), 8)
    k = np.arange(n) + 0.5
    z = k / n  # uniform in z on [0, 1] = equal area
    r = np.sqrt(1 - z * z)
    a = 2 * np.pi * k / GOLDEN
    return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)


def azel_grid(step_deg: float = 1.0) -> np.ndarray:
    """Regular az x el grid, az 0..360 (exclusive), el 0..90 (inclusive), degrees step. -> (G, 3).

    The nadir row (el 90) is one point. Order: el-major, az within.
    """
    az = np.arange(0.0, 360.0, step_deg)
    el = np.arange(0.0, 90.0 + 1e-9, step_deg)
    el = el[el < 90.0 - 1e-9]
    a, e = np.meshgrid(np.radians(az), np.radians(el))
    pts = dir_from_azel(a.ravel(), e.ravel())
    return np.vstack([pts, [[0.0, 0.0, 1.0]]])


def make_grid(kind: str = "fibonacci", spacing_deg: float = 2.5) -> np.ndarray:
    """``kind`` "fibonacci" (equal-area) or "azel" (regular degrees) -> (G, 3)."""
    if kind == "fibonacci":
        return fibonacci_hemisphere(spacing_deg)
    if kind == "azel":
        return azel_grid(spacing_deg)
    from wi2sar.errors import UserError

    raise UserError(f"grid kind: expected 'fibonacci' or 'azel', got {kind!r}")
