"""PrusaSlicer command line: slice an STL/3MF to G-code headless and read print time and filament use.

Settings measured on PrusaSlicer 2.5.0 (Debian) with cuts of the default lens (docs/fabrication.md): the
classic perimeter generator's overhang detection clips every perimeter loop of a layer against the whole
layer below, so its cost grows with the square of the lattice's holes per layer; on the 15 cm lens it never
left "Generating perimeters". Progress: PrusaSlicer's own "NN => stage" lines (line-buffered by stdbuf).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from wi2sar.errors import UserError

_FOOTER_BYTES = 256_000  # the print-time/filament comments and the config dump at the end of the G-code


@dataclass(frozen=True)
class SliceResult:
    gcode_path: str
    print_time: str  # as PrusaSlicer writes it, e.g. "5h 12m 3s"
    print_time_s: float
    filament_mm: float
    filament_cm3: float
    filament_g: float
    gcode_bytes: int
    seconds: float  # how long slicing took (wall clock)
    slicer_version: str  # from the G-code header, e.g. "PrusaSlicer 2.5.0"
    settings: tuple[str, ...]  # the command-line settings the mesh was sliced with

    def to_dict(self) -> dict:
        d = asdict(self)
        d["gcode"] = d.pop("gcode_path")
        d["slicer_seconds"] = d.pop("seconds")
        d["settings"] = list(self.settings)
        return d


def slicer_args(nozzle_mm: float, filament_diameter_mm: float, layer_mm: float = 0.2,
                density_g_cm3: float = 1.24, generator: str = "classic") -> list[str]:
    """Settings for a sheet-lattice lens (defaults of PrusaSlicer 2.5 otherwise). Why each non-default one:

    - ``--fill-density 100% --fill-pattern rectilinear``: the lattice walls are solid PLA (the permittivity
      is the PLA fraction), so everything inside a wall's perimeter is filled.
    - ``--perimeters 1``: the thickest walls are ~2 mm; one loop leaves the rest to the solid fill.
    - ``--perimeter-generator classic --thin-walls``: the outer walls are 0.42-0.5 mm, under one 0.45 mm
      extrusion; thin walls prints them as single lines (a cap cut at r >= 60 mm: filament 0.965 x the mesh
      volume with thin walls, 1.21 x without, from loops drawn around walls too thin for them). Arachne,
      with the settings below, took 1.5x the classic generator's wall time on a 2 mm equator cut (67 vs
      44 s) for 1.044 x the mesh volume (classic 1.021 x).
    - ``--no-overhangs``: overhang detection clips each perimeter loop against the whole layer below,
      quadratic in the holes per layer (10 mm equator slab of the default lens: not done after 390 s
      in that stage, 122 s without). The gyroid's walls are self-supporting, so no bridge flow is needed on them.
    - ``--top-solid-layers 0 --bottom-solid-layers 0``: at 100 % fill the solid shells add nothing but the
      cost of classifying the lattice's sloped faces as top/bottom/bridge surfaces (external surfaces and
      vertical shells: 18 of 46 s on an 80 mm cut) and bridge flow on them (+6 % filament).
    - ``--no-extra-perimeters``: sloped walls never need them here (same G-code size on an 80 mm cut, 2.7 s
      saved per 10 layers of it).
    - ``--seam-position random``: skips the seam visibility ray casts (28 of 254 s on the equator slab); a
      lattice has no visible seam face.
    - ``--filament-density``: so the G-code reports filament mass.
    """
    return ["--nozzle-diameter", f"{nozzle_mm:g}", "--filament-diameter", f"{filament_diameter_mm:g}",
            "--filament-density", f"{density_g_cm3:g}",
            "--layer-height", f"{layer_mm:g}", "--first-layer-height", f"{layer_mm:g}",
            "--fill-density", "100%", "--fill-pattern", "rectilinear", "--perimeter-generator", generator,
            "--thin-walls", "--perimeters", "1", "--no-overhangs", "--no-extra-perimeters",
            "--top-solid-layers", "0", "--bottom-solid-layers", "0", "--seam-position", "random",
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


def parse_filament_g(gcode: str) -> float | None:
    """Filament mass from '; total filament used [g] = X' (0 when no density was set); None if absent."""
    m = re.search(r"^; (?:total )?filament used \[g\] = ([\d.]+)", gcode, re.M)
    return float(m.group(1)) if m else None


def parse_version(head: str) -> str:
    """'; generated by PrusaSlicer 2.5.0 on ...' -> 'PrusaSlicer 2.5.0' ('PrusaSlicer' if absent)."""
    m = re.search(r"^; generated by (\S+ \S+)", head, re.M)
    return m.group(1) if m else "PrusaSlicer"


def parse_progress(line: str) -> tuple[int, str] | None:
    """PrusaSlicer's status line '20 => Generating perimeters' -> (20, 'Generating perimeters')."""
    m = re.match(r"^\s*(\d{1,3}) => (.+?)\s*$", line)
    return (int(m.group(1)), m.group(2)) if m else None


def find_slicer() -> str:
    exe = shutil.which("prusa-slicer") or shutil.which("prusa-slicer-console")
    if exe is None:
        raise UserError("--slice: PrusaSlicer not found; expected the 'prusa-slicer' command "
                        "(Debian/Ubuntu: apt install prusa-slicer)")
    return exe


def _read_ends(path: Path) -> tuple[str, str]:
    """(first 4 kB, last _FOOTER_BYTES) of a G-code file that may be hundreds of MB."""
    with path.open("rb") as fh:
        head = fh.read(4096)
        fh.seek(max(0, path.stat().st_size - _FOOTER_BYTES))
        tail = fh.read()
    return head.decode(errors="replace"), tail.decode(errors="replace")


def _run_with_progress(cmd: list[str], timeout_s: float, progress: bool) -> tuple[int, list[str], float]:
    """Run PrusaSlicer, echo its stage lines to a tqdm bar on stderr (elapsed time refreshed every second).

    Returns (return code, output lines, wall seconds); raises UserError past ``timeout_s``."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace")
    lines: list[str] = []
    bar = tqdm(total=100, desc="PrusaSlicer", unit="%", file=sys.stderr, leave=False, disable=not progress,
               bar_format="{desc}: {percentage:3.0f}% |{bar}| {elapsed}")

    def reader() -> None:
        assert proc.stdout is not None
        for ln in proc.stdout:
            lines.append(ln.rstrip("\n"))
            st = parse_progress(ln)
            if st is not None:  # stages run in parallel and report out of order: keep the highest figure
                bar.set_description_str(f"PrusaSlicer: {st[1][:40]}", refresh=False)
                bar.update(max(0, st[0] - bar.n))

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        while proc.poll() is None:
            if time.perf_counter() - t0 > timeout_s:
                proc.kill()
                proc.wait()
                raise UserError(f"--slice: PrusaSlicer did not finish within {timeout_s:g} s")
            bar.refresh()
            time.sleep(1.0)
    finally:
        th.join(timeout=10)
        bar.close()
    return proc.returncode, lines, time.perf_counter() - t0


def slice_mesh(mesh_path: str | Path, gcode_path: str | Path, nozzle_mm: float, filament_diameter_mm: float,
               timeout_s: float = 4 * 3600, density_g_cm3: float = 1.24, progress: bool = True) -> SliceResult:
    """Run ``prusa-slicer --export-gcode`` on the mesh with :func:`slicer_args`.

    UserError if PrusaSlicer is missing or exceeds ``timeout_s`` (the default lens took 24-48 min on two
    loaded cores); RuntimeError if it fails or writes no G-code."""
    exe = find_slicer()
    settings = slicer_args(nozzle_mm, filament_diameter_mm, density_g_cm3=density_g_cm3)
    gp = Path(gcode_path)
    gp.unlink(missing_ok=True)
    line_buffered = [sb, "-oL"] if (sb := shutil.which("stdbuf")) else []  # else its stages come at the end
    cmd = [*line_buffered, exe, "--export-gcode", "--loglevel", "1", "--output", str(gp), *settings, str(mesh_path)]
    rc, lines, seconds = _run_with_progress(cmd, timeout_s, progress)
    if rc != 0 or not gp.is_file():
        err = [ln for ln in lines if "error" in ln.lower()]
        raise RuntimeError(f"PrusaSlicer failed (rc {rc}): {' | '.join(err[-3:]) or ' | '.join(lines[-3:])}")
    head, tail = _read_ends(gp)
    pt, fmm, fcm3 = parse_gcode_footer(tail)
    fg = parse_filament_g(tail)
    return SliceResult(str(gp), pt, parse_time_s(pt), fmm, fcm3,
                       fg if fg else round(fcm3 * density_g_cm3, 2), gp.stat().st_size, round(seconds, 2),
                       parse_version(head), tuple(settings))
