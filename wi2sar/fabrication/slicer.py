"""PrusaSlicer command line: slice an STL/3MF to G-code headless and read print time and filament use."""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from wi2sar.errors import UserError


@dataclass(frozen=True)
class SliceResult:
    gcode_path: str
    print_time: str  # as PrusaSlicer writes it, e.g. "5h 12m 3s"
    print_time_s: float
    filament_mm: float
    filament_cm3: float
    seconds: float  # how long slicing took

    def to_dict(self) -> dict:
        return {"gcode": self.gcode_path, "print_time": self.print_time, "print_time_s": self.print_time_s,
                "filament_mm": self.filament_mm, "filament_cm3": self.filament_cm3, "slicer_seconds": self.seconds}


def slicer_args(nozzle_mm: float, filament_diameter_mm: float, layer_mm: float = 0.2,
                generator: str = "classic") -> list[str]:
    """Settings for a lattice lens: solid walls (100 % rectilinear fill), one perimeter, thin walls kept
    (classic + thin_walls: Arachne is the better single-line printer but ran > 10 min on a 5 cm lens)."""
    return ["--nozzle-diameter", f"{nozzle_mm:g}", "--filament-diameter", f"{filament_diameter_mm:g}",
            "--layer-height", f"{layer_mm:g}", "--first-layer-height", f"{layer_mm:g}",
            "--fill-density", "100%", "--fill-pattern", "rectilinear", "--perimeter-generator", generator,
            "--thin-walls", "--perimeters", "1",
            "--bed-shape", "0x0,300x0,300x300,0x300", "--center", "150,150"]


def parse_time_s(text: str) -> float:
    """'1d 2h 3m 4s' -> seconds."""
    units = {"d": 86400, "h": 3600, "m": 60, "s": 1}
    return float(sum(int(v) * units[u] for v, u in re.findall(r"(\d+)([dhms])", text)))


def parse_gcode_footer(gcode: str) -> tuple[str, float, float]:
    """(print time text, filament mm, filament cm3) from PrusaSlicer's G-code comments."""
    t = re.search(r"^; estimated printing time \(normal mode\) = (.+)$", gcode, re.M)
    mm = re.search(r"^; filament used \[mm\] = ([\d.]+)", gcode, re.M)
    cm3 = re.search(r"^; filament used \[cm3\] = ([\d.]+)", gcode, re.M)
    if not (t and mm and cm3):
        raise RuntimeError("PrusaSlicer G-code lacks print-time/filament comments")
    return t.group(1).strip(), float(mm.group(1)), float(cm3.group(1))


def slice_mesh(mesh_path: str | Path, gcode_path: str | Path, nozzle_mm: float, filament_diameter_mm: float,
               timeout_s: float = 3600) -> SliceResult:
    """Run ``prusa-slicer --export-gcode`` on the mesh; raises UserError if missing or if slicing fails."""
    import time

    exe = shutil.which("prusa-slicer") or shutil.which("prusa-slicer-console")
    if exe is None:
        raise UserError("--slice: PrusaSlicer not found; expected the 'prusa-slicer' command (Debian package)")
    cmd = [exe, "--export-gcode", "--output", str(gcode_path), *slicer_args(nozzle_mm, filament_diameter_mm),
           str(mesh_path)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    seconds = time.perf_counter() - t0
    gp = Path(gcode_path)
    if proc.returncode != 0 or not gp.is_file():
        err = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "error" in ln.lower()]
        raise RuntimeError(f"PrusaSlicer failed (rc {proc.returncode}): {' | '.join(err[-3:])}")
    text = gp.read_text(errors="replace")
    tail = text[-200_000:] if len(text) > 200_000 else text
    pt, fmm, fcm3 = parse_gcode_footer(tail)
    return SliceResult(str(gp), pt, parse_time_s(pt), fmm, fcm3, round(seconds, 2))
