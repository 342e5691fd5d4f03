"""Slow fabrication checks: the full default lens, and PrusaSlicer slicing its STL (-m slow)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from wi2sar.fabrication import build_lens_mesh
from wi2sar.spec import load_lens

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_default_lens_is_a_closed_manifold_with_shells_on_target(tmp_path):
    spec = load_lens(ROOT / "lenses/wifi-5g-15cm.toml")
    rep = build_lens_mesh(spec, tmp_path / "lens.stl", progress=False)
    c = rep.checks
    assert c.manifold_status == "NoError" and c.watertight and c.winding_consistent
    assert c.bodies == 1 and c.degenerate_faces == 0
    lattice = [s for s in rep.shells if not s.in_skin and s.r_inner_mm >= rep.cell_mm]
    assert len(lattice) >= 12 and all(abs(s.error) < 0.02 for s in lattice)
    assert 400 < rep.volume_cm3 < 560  # notes: about 467 cm^3 for the paper's lens


def gcode_layers_z_mm(path: Path) -> np.ndarray:
    """Heights of PrusaSlicer's ';LAYER_CHANGE' / ';Z:h' markers, read line by line (the file is ~0.3 GB)."""
    zs = []
    with path.open("rb") as fh:
        for ln in fh:
            if ln.startswith(b";Z:"):
                zs.append(float(ln[3:]))
    return np.asarray(zs)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("prusa-slicer") is None, reason="prusa-slicer not installed")
def test_prusaslicer_slices_the_default_lens_stl_and_the_report_shows_it(tmp_path):
    """PrusaSlicer 2.5 slices the 3.8 M-triangle default lens (24-48 min on two loaded cores)."""
    spec = load_lens(ROOT / "lenses/wifi-5g-15cm.toml")
    out = tmp_path / "lens.stl"
    rep = build_lens_mesh(spec, out, slice=True, picture=False, progress=False)
    assert rep.checks.watertight and rep.checks.manifold_status == "NoError"
    s = rep.to_dict()["slicer"]
    gcode = Path(s["gcode"])
    assert gcode.is_file() and gcode.stat().st_size == s["gcode_bytes"] > 50e6
    # every layer of the 150 mm sphere is there, 0.2 mm apart
    z = gcode_layers_z_mm(gcode)
    diameter_mm = 2e3 * spec.radius_m
    assert abs(z.max() - diameter_mm) < 0.5 and len(z) == pytest.approx(diameter_mm / 0.2, abs=3)
    assert np.all(np.diff(z) > 0)
    # filament: length x cross-section = volume, volume x density = mass (PrusaSlicer's own figures agree)
    area_mm2 = np.pi * (spec.material.filament_diameter_mm / 2) ** 2
    assert s["filament_mm"] * area_mm2 * 1e-3 == pytest.approx(s["filament_cm3"], rel=0.01)
    assert s["filament_g"] == pytest.approx(s["filament_cm3"] * spec.material.density_g_cm3, rel=0.01)
    # 100 % fill prints the walls solid: filament volume = mesh volume within 8 % (cuts of this lens measured
    # 0.965 x at r >= 60 mm, where thin walls are single lines, and 1.020 x on a 10 mm equator slab)
    assert 0.92 < s["filament_to_mesh_volume"] < 1.08
    # print time: a 0.4 mm nozzle deposits 0.5-15 mm^3/s on average (hotend limit ~15 mm^3/s)
    rate_mm3_s = s["filament_cm3"] * 1e3 / s["print_time_s"]
    assert 0.5 < rate_mm3_s < 15.0
    md = Path(str(out) + ".report.md").read_text()
    assert f"PrusaSlicer: print time {s['print_time']}" in md and "x the mesh volume" in md
