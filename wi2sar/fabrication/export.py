"""Export a manifold3d solid to STL or 3MF (trimesh; 3MF needs lxml), and load it back for checks (mm)."""

from __future__ import annotations

import os
from pathlib import Path

import manifold3d as m3d
import numpy as np

from wi2sar.errors import UserError

FORMATS = (".stl", ".3mf")


def check_output_path(path: str | Path, where: str = "--out") -> Path:
    """Refuse before any heavy work: unknown suffix, missing or unwritable folder, unwritable file."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise UserError(f"{where} {p}: expected a .stl or .3mf file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{where} {p}: folder {parent} does not exist")
    if p.is_dir():
        raise UserError(f"{where} {p}: is a folder; expected a file name ending in .stl or .3mf")
    if (p.exists() and not os.access(p, os.W_OK)) or not os.access(parent, os.W_OK):
        raise UserError(f"{where} {p}: not writable")
    return p


def mesh_arrays(solid: m3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float32 mm and faces (F, 3) uint32 of a solid."""
    mesh = solid.to_mesh()
    return np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)


def export_mesh(solid: m3d.Manifold, path: str | Path) -> int:
    """Write the solid as STL or 3MF (by suffix); returns the file size in bytes."""
    import trimesh

    v, f = mesh_arrays(solid)
    tm = trimesh.Trimesh(vertices=v.astype(np.float64), faces=f.astype(np.int64), process=False)
    p = Path(path)
    try:
        tm.export(str(p), file_type=p.suffix.lower().lstrip("."))
    except OSError as exc:
        raise UserError(f"--out {p}: cannot write ({exc.strerror or exc})") from None
    return p.stat().st_size


def load_mesh(path: str | Path):
    """The exported file as one trimesh.Trimesh (vertices merged, as a slicer reads it)."""
    import trimesh

    obj = trimesh.load(str(path), force="mesh", process=True)
    return obj


def manifold_from_trimesh(tm) -> m3d.Manifold:
    """manifold3d solid from a trimesh mesh (after a file round trip)."""
    return m3d.Manifold(m3d.Mesh(np.ascontiguousarray(tm.vertices, dtype=np.float32),
                                 np.ascontiguousarray(tm.faces, dtype=np.uint32)))


def collapse_short_edges(v: np.ndarray, f: np.ndarray, eps_mm: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge the ends of edges shorter than eps (tiny triangles the booleans leave where a lattice edge
    passes a sphere vertex) and drop the faces that vanish. Returns verts, faces, faces removed.
    (manifold3d's simplify keeps them: they lie on the seam between two input meshes.)"""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    short = np.linalg.norm(v[e[:, 0]].astype(np.float64) - v[e[:, 1]], axis=1) < eps_mm
    if not short.any():
        return v, f, 0
    e = e[short]
    n = len(v)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    f2 = label[f]
    keep = (f2[:, 0] != f2[:, 1]) & (f2[:, 1] != f2[:, 2]) & (f2[:, 2] != f2[:, 0])
    used, inv = np.unique(f2[keep], return_inverse=True)
    pos = np.zeros((label.max() + 1, 3))
    np.add.at(pos, label, v.astype(np.float64))
    pos /= np.bincount(label)[:, None]
    return pos[used].astype(np.float32), inv.reshape(-1, 3).astype(np.uint32), int((~keep).sum())


def clean_solid(solid: m3d.Manifold, eps_mm: float = 1e-3) -> tuple[m3d.Manifold, int]:
    """The solid without microscopic triangles; unchanged if collapsing them would break the manifold."""
    v, f = mesh_arrays(solid)
    v2, f2, removed = collapse_short_edges(v, f, eps_mm)
    if not removed:
        return solid, 0
    out = m3d.Manifold(m3d.Mesh(np.ascontiguousarray(v2), np.ascontiguousarray(f2)))
    if out.status() != m3d.Error.NoError or abs(out.volume() - solid.volume()) > 1e-6 * abs(solid.volume()):
        return solid, 0
    return out, removed
