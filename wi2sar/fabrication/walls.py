"""Sheet-Gyroid wall thickness: w = 2 t / |grad g| on the mid-surface, thin walls against the nozzle, and
the check that a mesh resolution can represent the thinnest wall."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wi2sar.errors import UserError
from wi2sar.fabrication.calibration import Calibration

# raw mesh off by > 10 % on the thinnest wall: refused (measured, 10 mm cell: 1.5 mm step 4 %, 2 mm 13 %)
MAX_MESH_BIAS = 0.10


def wall_range_mm(t: np.ndarray, cell_mm: float, cal: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Thinnest and thickest wall (mm) of the sheet |g| <= t: 2 t / (k |grad g|), |grad g| in its range."""
    k = 2 * np.pi / cell_mm
    t = np.asarray(t, dtype=float)
    return 2 * t / (k * cal.grad_max), 2 * t / (k * cal.grad_min)


@dataclass(frozen=True)
class WallReport:
    """Walls of the designed lattice: the thinnest anywhere, and where walls fall below the nozzle."""

    min_wall_mm: float
    max_wall_mm: float
    nozzle_mm: float
    thin_from_r_mm: float | None  # walls thinner than the nozzle occur for r in [from, to] (None: nowhere)
    thin_to_r_mm: float | None
    thin_volume_fraction: float  # share of the lattice volume (by radius) that has sub-nozzle walls

    def to_dict(self) -> dict:
        return {"min_wall_mm": round(self.min_wall_mm, 4), "max_wall_mm": round(self.max_wall_mm, 4),
                "nozzle_mm": self.nozzle_mm, "thin_walls": None if self.thin_from_r_mm is None else {
                    "r_from_mm": round(self.thin_from_r_mm, 2), "r_to_mm": round(self.thin_to_r_mm, 2),
                    "volume_fraction_of_lens": round(self.thin_volume_fraction, 4),
                    "note": "walls thinner than the nozzle: print with single-line thin walls (Arachne)"}}


def wall_report(r_mm: np.ndarray, t_exact: np.ndarray, cell_mm: float, nozzle_mm: float,
                cal: Calibration) -> WallReport:
    """Walls along radii r (R,) mm for exact-field thickness t (R,); thin = thinnest wall below the nozzle."""
    wmin, wmax = wall_range_mm(t_exact, cell_mm, cal)
    thin = wmin < nozzle_mm
    w = r_mm**2
    if thin.any():
        lo, hi = float(r_mm[thin].min()), float(r_mm[thin].max())
        share = float(w[thin].sum() / w.sum())
    else:
        lo = hi = None
        share = 0.0
    return WallReport(float(wmin.min()), float(wmax.max()), nozzle_mm, lo, hi, share)


def check_resolution(h_mm: float, cell_mm: float, min_wall_mm: float, raw_bias: float, where: str) -> None:
    """Refuse a grid step that cannot represent the lattice (UserError naming ``where``).

    Each sheet face is meshed on its own with vertices snapped onto it, so a step above the wall thickness
    still resolves the wall while the raw (uncalibrated) mesh bias on the thinnest wall stays small; the
    limit is that bias (MAX_MESH_BIAS) and a quarter of the cell (the gyroid surface itself).
    """
    if h_mm > cell_mm / 4:
        raise UserError(f"{where}: resolution {h_mm:g} mm is larger than a quarter of the {cell_mm:g} mm gyroid "
                        f"cell; expected <= {cell_mm / 4:g} mm")
    if abs(raw_bias) > MAX_MESH_BIAS:
        raise UserError(f"{where}: resolution {h_mm:g} mm is too coarse for the thinnest wall ({min_wall_mm:.2f} "
                        f"mm): the raw mesh is off by {100 * raw_bias:+.0f} % there "
                        f"(limit {100 * MAX_MESH_BIAS:.0f} %); "
                        f"expected a finer step (about {0.15 * cell_mm:.2g} mm or less)")
