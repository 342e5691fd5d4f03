"""``build_lens_mesh``: lens spec -> printable graded sheet-Gyroid mesh (STL/3MF) + verified print report.

Steps: target alpha(r) (:mod:`fraction`) -> t(r) from the cell calibration corrected for this mesher at this
resolution (:mod:`calibration`, :func:`mesher.block_fraction`) -> walls (:mod:`walls`) -> half-field meshes
and exact booleans with the sphere, skin, mounting face and pockets -> export -> measurements on the
exported file (:mod:`report`) -> optional PrusaSlicer run (:mod:`slicer`). Geometry in millimetres.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import manifold3d as m3d
import numpy as np

from wi2sar.errors import UserError
from wi2sar.fabrication import calibration, export, features, fraction, mesher, report, walls
from wi2sar.fabrication.field import Clip, Thickness, centred_grid
from wi2sar.spec import LensSpec

DEFAULT_RESOLUTION_MM = 1.0  # prints faithfully: every 5 mm shell within 0.02 after calibration (docs)


@dataclass(frozen=True)
class BuildOptions:
    resolution_mm: float | None = None  # grid step; None: min(1 mm, cell / 10)
    skin_mm: float | None = None  # None: the spec's [fabrication] skin_m; 0: no skin
    pockets: bool = True  # shallow pockets at the layout's antenna positions (if the spec has a layout)
    pocket_depth_mm: float | None = None  # None: 0.4 x the skin (0.25 mm without a skin)
    mount_face_mm: float = 0.0  # diameter of a flat mounting face on top (-z); 0: none
    mount_plate_mm: float = 2.0  # solid plate under the mounting face
    slab_layers: int | None = 24  # grid layers per marching-cubes slab; None: one marching cubes
    calibrate_mesh: bool = True  # correct t for this mesher at this resolution
    measure: bool = True  # reload the exported file and measure shells/topology
    picture: bool = True
    markdown: bool = True
    slice: bool = False  # run PrusaSlicer on the result (STL; a 3MF is sliced as is)
    progress: bool = True


@lru_cache(maxsize=1)
def cell_calibration() -> calibration.Calibration:
    return calibration.calibrate()


def resolve_resolution(spec: LensSpec, opts: BuildOptions) -> float:
    a_mm = spec.fabrication.cell_m * 1e3
    h = opts.resolution_mm if opts.resolution_mm is not None else min(DEFAULT_RESOLUTION_MM, a_mm / 10)
    if not (h > 0 and np.isfinite(h)):
        raise UserError(f"--resolution-mm {h}: expected a positive grid step in mm (e.g. 1.0)")
    return float(h)


def check_geometry(spec: LensSpec, h_mm: float, skin_mm: float, opts: BuildOptions) -> None:
    """Refuse specs/options the mesher cannot honour (UserError naming the field)."""
    src = spec.source or "<spec>"
    R, a = spec.radius_m * 1e3, spec.fabrication.cell_m * 1e3
    if a >= R:
        raise UserError(f"{src}: [fabrication] cell_m {a / 1e3:g}: the cell is larger than the lens radius "
                        f"{R / 1e3:g} m; expected a cell smaller than the radius")
    if not 0 <= skin_mm < R / 2:
        raise UserError(f"--skin-mm {skin_mm:g}: expected a skin thickness >= 0 and below half the radius")
    if h_mm > R / 8:
        raise UserError(f"--resolution-mm {h_mm:g}: expected a grid step <= {R / 8:g} mm for a {R:g} mm radius")
    if opts.pocket_depth_mm is not None and skin_mm > 0 and not 0 <= opts.pocket_depth_mm < 0.9 * skin_mm:
        raise UserError(f"--pocket-depth-mm {opts.pocket_depth_mm:g}: expected a depth below 90 % of the "
                        f"{skin_mm:g} mm skin")
    if opts.mount_face_mm and not 0 < opts.mount_face_mm < R:
        raise UserError(f"--mount-face-mm {opts.mount_face_mm:g}: expected a face diameter in (0, {R:g}) mm")


def thickness_profile(spec: LensSpec, cal: calibration.Calibration, r_max_mm: float, step_mm: float = 0.25
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radii (K,) mm, target alpha (K,), and the level-set half-thickness t (K,) the calibration gives."""
    r = np.arange(0.0, r_max_mm + step_mm, step_mm)
    alpha = fraction.target_fraction(spec, r * 1e-3)
    return r, alpha, cal.t_for_alpha(alpha)


def mesh_calibration(cal: calibration.Calibration, t_range: tuple[float, float], cell_mm: float, h_mm: float,
                     n_probe: int = 5) -> tuple[calibration.Calibration, float]:
    """Calibration corrected for this mesher at h (block meshes), and the raw bias at the thinnest wall."""
    t_probe = np.linspace(t_range[0], t_range[1], n_probe) if t_range[1] > t_range[0] else np.array([t_range[0]])
    measured = np.array([mesher.block_fraction(float(t), cell_mm, h_mm) for t in t_probe])
    if len(t_probe) == 1:
        t_probe, measured = np.r_[t_probe, t_probe + 0.05], np.r_[measured, mesher.block_fraction(
            float(t_probe[0] + 0.05), cell_mm, h_mm)]
    raw_bias = float(measured[0] / cal.alpha_for_t(t_probe[0]) - 1.0)
    return calibration.mesh_corrected(cal, t_probe, measured, f"mesh@{h_mm:g}mm"), raw_bias


def reversed_faces(solid: m3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    v, f = export.mesh_arrays(solid)
    return v, f[:, ::-1]


def concat_arrays(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Disjoint closed surfaces (verts, faces) as one mesh -- no boolean needed."""
    vs, fs, n = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f.astype(np.int64) + n)
        n += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def skinned_body(half_solid, R: float, skin: float, face_z: float | None, plate: float,
                 cut: m3d.Manifold | None, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Body with a solid skin, as mesh arrays (mm), from ``half_solid(sign)`` -> the half-field solid.

    Sheet = A ^ B with A = {g < t}, B = {g > -t}. The air is (inner - A) + (inner - B): two disjoint
    labyrinths strictly inside the skin, so the body is the outer solid (with pockets) minus them -- the
    outer surface plus the two labyrinth surfaces reversed. That is two small booleans, each with one
    half-field (only one half-field in memory at a time), instead of A ^ B ^ clip + skin.
    """
    outer = features.capped_ball(R, face_z, segments)
    p = max(skin, plate) if face_z is not None else 0.0
    inner = features.capped_ball(R - skin, None if face_z is None else face_z + p, segments)
    if cut is not None:
        outer = outer - cut
    parts = [export.mesh_arrays(outer)]
    for sign in (+1, -1):
        air = inner - half_solid(sign)
        v, f = export.mesh_arrays(air)
        del air
        parts.append((v, f[:, ::-1]))
    return concat_arrays(parts)


def unskinned_body(a: m3d.Manifold, b: m3d.Manifold, R: float, face_z: float | None, plate: float,
                   cut: m3d.Manifold | None, segments: int) -> m3d.Manifold:
    """Body without a skin: (A ^ outer) ^ B minus the pockets (plate under a mounting face added first)."""
    outer = features.capped_ball(R, face_z, segments)
    if face_z is not None:  # plate on the sheet, then one cut by the outer solid: no coincident faces
        slab = m3d.Manifold.cube((2 * R + 4, 2 * R + 4, plate + 1.0), center=True)
        body = ((a ^ b) + slab.translate((0.0, 0.0, face_z + 0.5 * (plate - 1.0)))) ^ outer
    else:
        body = (a ^ outer) ^ b
    return body - cut if cut is not None else body


def drop_fragments(body: m3d.Manifold, keep_fraction: float = 1e-3) -> tuple[m3d.Manifold, int]:
    """Remove loose pieces smaller than keep_fraction of the largest (they would fall off the print)."""
    parts = body.decompose()
    if len(parts) <= 1:
        return body, 0
    vols = np.array([p.volume() for p in parts])
    keep = [p for p, v in zip(parts, vols, strict=True) if v >= keep_fraction * vols.max()]
    return m3d.Manifold.batch_boolean(keep, m3d.OpType.Add) if len(keep) > 1 else keep[0], len(parts) - len(keep)


def build_lens_mesh(spec: LensSpec, out_path: str | Path, options: BuildOptions | None = None, **kw
                    ) -> report.PrintReport:
    """Mesh the lens, write ``out_path`` (.stl or .3mf), measure the written file, and return the report.

    ``kw`` overrides fields of ``options`` (e.g. ``resolution_mm=0.8, skin_mm=0``). Also writes
    ``<out>.report.md`` and ``<out>.cutaway.png`` next to the mesh (unless disabled).
    """
    from tqdm import tqdm

    opts = replace(options or BuildOptions(), **kw)
    t_start = time.perf_counter()
    out = export.check_output_path(out_path)
    h = resolve_resolution(spec, opts)
    skin = spec.fabrication.skin_m * 1e3 if opts.skin_mm is None else float(opts.skin_mm)
    check_geometry(spec, h, skin, opts)
    R, a = spec.radius_m * 1e3, spec.fabrication.cell_m * 1e3
    k = 2 * np.pi / a
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    cal = cell_calibration()
    r, alpha, t_exact = thickness_profile(spec, cal, R + 3 * h)
    lattice = r <= R - skin
    wall = walls.wall_report(r[lattice], t_exact[lattice], a, spec.fabrication.nozzle_m * 1e3, cal)
    raw_bias = 0.0
    mcal = cal
    if opts.calibrate_mesh:
        mcal, raw_bias = mesh_calibration(cal, (float(t_exact.min()), float(t_exact.max())), a, h)
    walls.check_resolution(h, a, wall.min_wall_mm, raw_bias, f"--resolution-mm {h:g}")
    thickness = Thickness(r, mcal.t_for_alpha(alpha))
    timings["calibration"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    grid = centred_grid(R + 3 * h, h)
    clip = Clip("sphere", R + 2 * h)
    bar = (lambda it: tqdm(it, desc="gyroid slabs", file=sys.stderr, leave=False)) if opts.progress else None
    segments = features.sphere_segments(R, h)
    depth = opts.pocket_depth_mm if opts.pocket_depth_mm is not None else (0.4 * skin if skin > 0 else 0.25)
    face_z = -(R - features.flat_depth_mm(R, opts.mount_face_mm)) if opts.mount_face_mm else None
    pockets: list[features.Pocket] = []
    lp = spec.layout_path()
    if opts.pockets and lp is not None:
        from wi2sar.array.layout import load_layout

        lay = load_layout(lp)
        pockets = features.pockets_for_layout(lay.tags, lay.look_dirs(), R, spec.element.length_m * 1e3,
                                              spec.element.width_m * 1e3, face_z)
    cut = features.pocket_cut(pockets, R, face_z, depth, segments)

    def half(sign: int) -> m3d.Manifold:
        return mesher.mesh_half_field(grid, thickness, k, sign, clip, opts.slab_layers, progress=bar)

    dropped = 0
    if skin > 0:
        v, f = skinned_body(half, R, skin, face_z, opts.mount_plate_mm, cut, segments)
    else:
        body, dropped = drop_fragments(unskinned_body(half(+1), half(-1), R, face_z, opts.mount_plate_mm, cut,
                                                      segments))
        v, f = export.mesh_arrays(body)
        del body
    timings["mesh_and_booleans"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    collapsed = 0
    for eps_mm in (1e-3, 1e-4, 2e-5):  # the largest collapse that keeps every edge two-sided
        touched: list = []
        v2, f2, n = export.collapse_short_edges(v, f, eps_mm, touched)
        if n == 0:
            break
        if export.is_closed_oriented_near(f2, len(v2), touched[0]):  # (v, f) is closed: check the merges
            v, f, collapsed = v2, f2, n
            break
    del v2, f2
    triangles, volume_mm3 = len(f), export.signed_volume(v, f)  # the closed 2-manifold check: after reload
    timings["clean_and_check"] = time.perf_counter() - t0

    deviation = report.surface_deviation_mm(v, f, thickness, k, R - max(skin, depth) - h,
                                            z_min_mm=None if face_z is None else face_z + opts.mount_plate_mm + h
                                            ) if opts.measure else {}
    t0 = time.perf_counter()
    file_bytes = export.export_arrays(v, f, out)
    timings["export"] = time.perf_counter() - t0
    geometry_s = time.perf_counter() - t_start

    mat = spec.material
    mass_g = volume_mm3 * 1e-3 * mat.density_g_cm3
    fil_area_mm2 = np.pi * (mat.filament_diameter_mm / 2) ** 2
    edges = report.shell_edges_mm(R, skin)
    targets = fraction.shell_target_fractions(spec, edges * 1e-3)
    if skin > 0:
        targets[-1] = 1.0
    shells: list[report.Shell] = []
    checks = report.MeshChecks("not measured", False, False, 0, 0, -1)
    picture = None
    written = None
    if opts.measure:
        t0 = time.perf_counter()
        written = export.verify_written(out, v, f)  # the file is exactly (v, f): measure the arrays
        timings["verify_file"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        solid = m3d.Manifold(m3d.Mesh(np.require(v, np.float32, ["C", "W"]), np.require(f, np.uint32, ["C", "W"])))
        checks = report.mesh_checks_arrays(v, f, solid)
        timings["topology"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        shells = report.measure_shells_arrays(v, f, edges, targets, skin)
        timings["shells"] = time.perf_counter() - t0
        if opts.picture:
            t0 = time.perf_counter()
            picture = report.cut_away_png(solid, shells, str(out) + ".cutaway.png",
                                          f"{spec.name}: graded sheet gyroid, {h:g} mm mesh")
            timings["picture"] = time.perf_counter() - t0
        del solid
    del v, f
    lattice_shells = [s for s in shells if not s.in_skin and s.r_inner_mm >= a - 1e-9]
    max_err = max((abs(s.error) for s in lattice_shells), default=None)  # None: no shell beyond one cell
    slicer = None
    if opts.slice:
        from wi2sar.fabrication.slicer import slice_mesh

        res = slice_mesh(out, str(out) + ".gcode", spec.fabrication.nozzle_m * 1e3, mat.filament_diameter_mm,
                         density_g_cm3=mat.density_g_cm3, progress=opts.progress)
        slicer = res.to_dict()
    feats = {"pockets": [{"tag": p.tag, "centre_mm": [round(c, 3) for c in p.centre_mm],
                          "on_mount_face": p.on_mount_face} for p in pockets],
             "pocket_depth_mm": depth if pockets else 0.0, "pocket_size_mm": [spec.element.length_m * 1e3,
                                                                              spec.element.width_m * 1e3],
             "mount_face_diameter_mm": opts.mount_face_mm, "mount_face_z_mm": face_z,
             "loose_fragments_dropped": dropped, "microscopic_faces_collapsed": collapsed}
    rep = report.PrintReport(
        lens=spec.name, out_path=str(out), format=out.suffix.lower().lstrip("."), resolution_mm=h, skin_mm=skin,
        cell_mm=a, mixing_rule=spec.fabrication.mixing_rule, triangles=int(triangles),
        volume_cm3=volume_mm3 * 1e-3, mass_g=mass_g, filament_m=volume_mm3 / fil_area_mm2 * 1e-3,
        cost_usd=mass_g * 1e-3 * mat.cost_usd_per_kg, min_wall_mm=wall.min_wall_mm, walls=wall.to_dict(),
        shells=shells, max_shell_error=max_err, checks=checks, file_bytes=int(file_bytes),
        seconds=round(geometry_s, 3), timings_s={k_: round(v, 3) for k_, v in timings.items()},
        calibration={"raw_mesh_bias_thinnest_wall": raw_bias, **mcal.to_dict()}, features=feats,
        slicer=slicer, picture=picture, extra={"surface_deviation_mm": deviation, "written_file": written})
    if opts.markdown:
        Path(str(out) + ".report.md").write_text(rep.to_markdown())
    return rep
