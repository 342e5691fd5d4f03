"""Sheet-Gyroid calibration: level-set half-thickness t <-> PLA volume fraction alpha.

The sheet is ``|g| <= t`` with ``g = sin x cos y + sin y cos z + sin z cos x`` (x = k * position, k = 2 pi / a).
:func:`sheet_fraction` integrates it numerically over one unit cell (midpoint rule); :func:`calibrate`
tabulates it and fits a cubic t(alpha). The mesher's flat facets bias thin walls, so
:func:`mesh_corrected` re-measures alpha on meshes of a small block made by the very same mesher at the
working resolution and inverts that table (see :mod:`wi2sar.fabrication.mesher`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

T_MAX = 1.5  # max |g| of the gyroid: the sheet fills the cell at t >= 1.5


def gyroid(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """g at phase coordinates (radians, any broadcastable shape)."""
    sx, cx, sy, cy, sz, cz = np.sin(x), np.cos(x), np.sin(y), np.cos(y), np.sin(z), np.cos(z)
    return sx * cy + sy * cz + sz * cx


def gyroid_grad(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """d g / d(x, y, z) in phase coordinates: (...,) -> (..., 3); multiply by k for 1/length."""
    sx, cx, sy, cy, sz, cz = np.sin(x), np.cos(x), np.sin(y), np.cos(y), np.sin(z), np.cos(z)
    return np.stack([cx * cy - sz * sx, cy * cz - sx * sy, cz * cx - sy * sz], axis=-1)


def _cell_g(samples: int) -> np.ndarray:
    u = (np.arange(samples, dtype=np.float64) + 0.5) * (2 * np.pi / samples)
    return gyroid(u[:, None, None], u[None, :, None], u[None, None, :]).astype(np.float32)


def sheet_fraction(t: np.ndarray, samples: int = 128) -> np.ndarray:
    """Volume fraction of ``|g| <= t`` in one unit cell, ``samples^3`` midpoint samples. t: (T,) -> (T,)."""
    g = np.sort(np.abs(_cell_g(samples)).ravel())
    return np.searchsorted(g, np.asarray(t, dtype=np.float32), side="right") / g.size


def mid_surface_gradient_range(samples: int = 96) -> tuple[float, float]:
    """min/max of |grad g| (phase units) on the mid-surface g = 0, from Newton-projected cell samples."""
    u = (np.arange(samples) + 0.5) * (2 * np.pi / samples)
    p = np.stack(np.meshgrid(u, u, u, indexing="ij"), axis=-1).reshape(-1, 3)
    g = gyroid(*p.T)
    p = p[np.abs(g) < 0.1]
    for _ in range(4):
        gr = gyroid_grad(*p.T)
        p = p - (gyroid(*p.T) / (gr * gr).sum(1))[:, None] * gr
    n = np.linalg.norm(gyroid_grad(*p.T), axis=1)
    return float(n.min()), float(n.max())


@dataclass(frozen=True)
class Calibration:
    """t <-> alpha for the sheet gyroid. Tables (T,), fit coefficients of t(alpha) = c0 + c1 a + c2 a^2 + c3 a^3."""

    t: np.ndarray
    alpha: np.ndarray
    fit: tuple[float, float, float, float]
    fit_max_error: float
    grad_min: float  # |grad g| range on g = 0, phase units (x k for 1/length)
    grad_max: float
    source: str = "cell"  # "cell": exact field; "mesh@H": measured on the mesher's output at resolution H

    def t_for_alpha(self, alpha: np.ndarray) -> np.ndarray:
        """Level-set half-thickness for a PLA fraction (table interpolation; monotone). (...,) -> (...,)."""
        return np.interp(np.clip(alpha, 0.0, 1.0), self.alpha, self.t)

    def alpha_for_t(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.t, self.alpha)

    def to_dict(self) -> dict:
        return {"source": self.source, "t": [round(float(v), 5) for v in self.t],
                "alpha": [round(float(v), 5) for v in self.alpha], "fit_t_of_alpha": list(self.fit),
                "fit_max_error": self.fit_max_error, "grad_range_on_mid_surface": [self.grad_min, self.grad_max]}


def _fit(t: np.ndarray, alpha: np.ndarray) -> tuple[tuple[float, float, float, float], float]:
    ok = (alpha > 0) & (alpha < 0.98)
    c = np.polynomial.polynomial.polyfit(alpha[ok], t[ok], 3)
    err = float(np.abs(np.polynomial.polynomial.polyval(alpha[ok], c) - t[ok]).max())
    return tuple(float(v) for v in c), err  # type: ignore[return-value]


def calibrate(samples: int = 128, n_t: int = 61) -> Calibration:
    """Numerical calibration over one unit cell: table of n_t thicknesses in [0, 1.5] plus the cubic fit."""
    t = np.linspace(0.0, T_MAX, n_t)
    alpha = sheet_fraction(t, samples)
    alpha[-1] = 1.0
    fit, err = _fit(t, alpha)
    gmin, gmax = mid_surface_gradient_range()
    return Calibration(t, alpha, fit, err, gmin, gmax)


def mesh_corrected(cal: Calibration, t_probe: np.ndarray, alpha_measured: np.ndarray, label: str) -> Calibration:
    """Calibration whose table maps alpha to the t that the *mesher* must be given to deliver alpha.

    ``t_probe`` (P,) thicknesses were meshed; ``alpha_measured`` (P,) are the fractions measured on those
    meshes. The relative bias alpha_measured / alpha_exact(t) is interpolated in t and applied to the table.
    """
    exact = cal.alpha_for_t(t_probe)
    ratio = np.asarray(alpha_measured) / np.maximum(exact, 1e-9)
    alpha_mesh = cal.alpha * np.interp(cal.t, t_probe, ratio)
    alpha_mesh[-1] = 1.0
    alpha_mesh = np.maximum.accumulate(np.minimum(alpha_mesh, 1.0))
    fit, err = _fit(cal.t, alpha_mesh)
    return Calibration(cal.t, alpha_mesh, fit, err, cal.grad_min, cal.grad_max, source=label)
