"""Slow fabrication checks: the full default lens, and PrusaSlicer slicing its STL (-m slow)."""

from __future__ import annotations

import shutil
from pathlib import Path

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


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("prusa-slicer") is None, reason="prusa-slicer not installed")
def test_prusaslicer_slices_the_default_lens_stl_and_the_report_shows_it(tmp_path):
    spec = load_lens(ROOT / "lenses/wifi-5g-15cm.toml")
    rep = build_lens_mesh(spec, tmp_path / "lens.stl", slice=True, picture=False, progress=False)
    s = rep.slicer
    assert s is not None and s["print_time_s"] > 3600 and s["filament_mm"] > 0
    # the slicer's filament volume is close to the mesh volume (solid walls, 100 % fill)
    assert 0.7 * rep.volume_cm3 < s["filament_cm3"] < 1.3 * rep.volume_cm3
    assert "PrusaSlicer: print time" in Path(str(tmp_path / "lens.stl") + ".report.md").read_text()
    assert rep.checks.watertight and rep.checks.manifold_status == "NoError"
