"""Fabrication: target permittivity -> PLA fraction -> graded sheet-Gyroid -> printable, verified STL/3MF.

Pipeline (each step its own module): :mod:`fraction` (eps -> alpha by the spec's mixing rule),
:mod:`calibration` (alpha -> level-set thickness t, with the mesh-resolution correction), :mod:`walls`
(wall thickness, thin walls, resolution check), :mod:`field` (the two smooth half-fields on a grid),
:mod:`mesher` (marching cubes slab by slab, Newton snaps, manifold3d booleans), :mod:`features`
(antenna pockets, mounting face), :mod:`export` (STL/3MF), :mod:`report` (print report, shells, picture),
:mod:`slicer` (PrusaSlicer CLI). The lead calls :func:`build_lens_mesh`.
"""

from wi2sar.fabrication.build import BuildOptions, build_lens_mesh

__all__ = ["BuildOptions", "build_lens_mesh"]
