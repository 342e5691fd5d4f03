"""Export a mesh to STL (trimesh) or 3MF, and load it back for checks (mm).

3MF is written here, streaming the XML with numpy: trimesh's writer builds one lxml element per vertex
(38 s for the 3.8 M-triangle lens on 2 cores); the file is the same 3MF core-spec model trimesh reads back.
"""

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


_CONTENT_TYPES = ('<?xml version="1.0" encoding="UTF-8"?>\n<Types xmlns="http://schemas.openxmlformats.org/'
                  'package/2006/content-types"><Default Extension="rels" ContentType="application/vnd.openxmlformats-'
                  'package.relationships+xml"/><Default Extension="model" ContentType="application/vnd.ms-package.'
                  '3dmanufacturing-3dmodel+xml"/></Types>')
_RELS = ('<?xml version="1.0" encoding="UTF-8"?>\n<Relationships xmlns="http://schemas.openxmlformats.org/package/'
         '2006/relationships"><Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/'
         '3dmanufacturing/2013/01/3dmodel"/></Relationships>')


def _rows(fmt: str, a: np.ndarray, chunk: int = 200_000):
    for i in range(0, len(a), chunk):
        part = a[i:i + chunk]
        yield ((fmt * len(part)) % tuple(part.ravel().tolist())).encode()


def write_3mf(path: str | Path, v: np.ndarray, f: np.ndarray, name: str = "lens") -> None:
    """3MF (core spec, unit mm) of verts (V, 3) and faces (F, 3), one object, deflate level 1."""
    import zipfile

    head = ('<?xml version="1.0" encoding="UTF-8"?>\n<model unit="millimeter" xml:lang="en-US" '
            'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
            f'<resources><object id="1" name="{name}" type="model"><mesh><vertices>\n')
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        z.writestr("[Content_Types].xml", _CONTENT_TYPES)
        z.writestr("_rels/.rels", _RELS)
        with z.open("3D/3dmodel.model", "w", force_zip64=True) as fh:
            fh.write(head.encode())
            for b in _rows('<vertex x="%.5f" y="%.5f" z="%.5f"/>\n', np.asarray(v, dtype=np.float64)):
                fh.write(b)
            fh.write(b"</vertices><triangles>\n")
            for b in _rows('<triangle v1="%d" v2="%d" v3="%d"/>\n', np.asarray(f, dtype=np.int64)):
                fh.write(b)
            fh.write(b'</triangles></mesh></object></resources><build><item objectid="1"/></build></model>\n')


def export_arrays(v: np.ndarray, f: np.ndarray, path: str | Path) -> int:
    """Write verts (V, 3) mm / faces (F, 3) as STL or 3MF (by suffix); returns the file size in bytes."""
    import trimesh

    p = Path(path)
    try:
        if p.suffix.lower() == ".3mf":
            write_3mf(p, v, f, p.stem)
        else:
            tm = trimesh.Trimesh(vertices=np.asarray(v, np.float64), faces=np.asarray(f, np.int64), process=False)
            tm.export(str(p), file_type="stl")
    except OSError as exc:
        raise UserError(f"--out {p}: cannot write ({exc.strerror or exc})") from None
    return p.stat().st_size


def export_mesh(solid: m3d.Manifold, path: str | Path) -> int:
    """Write the solid as STL or 3MF (by suffix); returns the file size in bytes."""
    v, f = mesh_arrays(solid)
    return export_arrays(v, f, path)


def load_mesh(path: str | Path):
    """The exported file as one trimesh.Trimesh (vertices merged, as a slicer reads it)."""
    import trimesh

    obj = trimesh.load(str(path), force="mesh", process=True)
    return obj


_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def read_stl_triangles(path: str | Path) -> np.ndarray:
    """Corner coordinates (F, 3, 3) float32 of a binary STL, read with numpy."""
    with open(path, "rb") as fh:
        fh.seek(80)
        n = int(np.frombuffer(fh.read(4), "<u4")[0])
        rec = np.fromfile(fh, dtype=_STL_RECORD, count=n)
    if len(rec) != n:
        raise RuntimeError(f"{path}: truncated STL ({len(rec)} of {n} triangles)")
    return rec["v"]


def read_3mf_arrays(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of a one-object 3MF as written by ``write_3mf`` (numpy parse)."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        xml = z.read("3D/3dmodel.model")
    head, rest = xml.split(b"<vertices>", 1)
    vpart, rest = rest.split(b"</vertices>", 1)
    tpart = rest.split(b"<triangles>", 1)[1].split(b"</triangles>", 1)[0]
    keep = bytes(range(256)).translate(None, b"0123456789.-")  # "%.5f": no exponents
    table = bytes.maketrans(keep, b" " * len(keep))
    v = np.array(vpart.translate(table).split(), dtype=np.float64).reshape(-1, 3)
    tpart = tpart.replace(b"v1=", b"").replace(b"v2=", b"").replace(b"v3=", b"")
    f = np.array(tpart.translate(table).split(), dtype=np.int64).reshape(-1, 3)
    return v, f


def verify_written(path: str | Path, v: np.ndarray, f: np.ndarray) -> dict:
    """Prove the written file is exactly the mesh (v (V, 3), f (F, 3)): same triangles, corner by corner, and
    no two vertices with equal file coordinates (so a reader that merges equal vertices, as slicers and
    trimesh do, rebuilds exactly f). Raises RuntimeError otherwise; returns what was compared."""
    p = Path(path)
    f = np.asarray(f, dtype=np.int64)
    if p.suffix.lower() == ".stl":
        v_file = np.asarray(v, dtype=np.float32)
        tri = read_stl_triangles(p)
        same = len(tri) == len(f) and all(np.array_equal(tri[i0:i0 + 1_000_000], v_file[f[i0:i0 + 1_000_000]])
                                          for i0 in range(0, len(f), 1_000_000))
        tol = 0.0
    else:
        v_file, f_file = read_3mf_arrays(p)
        tol = 5.1e-6  # coordinates written to 1e-5 mm
        same = (f_file.shape == f.shape and np.array_equal(f_file, f) and v_file.shape == np.shape(v)
                and float(np.abs(v_file - np.asarray(v, np.float64)).max()) <= tol)
    if not same:
        raise RuntimeError(f"{p}: the written file differs from the mesh that was measured")
    distinct = len(np.unique(np.ascontiguousarray(v_file).view(np.dtype((np.void, v_file.dtype.itemsize * 3)))))
    if distinct != len(v_file):
        raise RuntimeError(f"{p}: {len(v_file) - distinct} vertices coincide in the file (a reader would merge them)")
    return {"triangles": int(len(f)), "vertices": int(len(v_file)), "max_coordinate_error_mm": tol,
            "distinct_vertices": True}


def manifold_from_trimesh(tm) -> m3d.Manifold:
    """manifold3d solid from a trimesh mesh (after a file round trip)."""
    return m3d.Manifold(m3d.Mesh(np.ascontiguousarray(tm.vertices, dtype=np.float32),
                                 np.ascontiguousarray(tm.faces, dtype=np.uint32)))


def collapse_short_edges(v: np.ndarray, f: np.ndarray, eps_mm: float, touched: list | None = None
                         ) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge the ends of edges shorter than eps (tiny triangles the booleans leave where a lattice edge
    passes a sphere vertex) and drop the faces that vanish. Returns verts, faces, faces removed; if
    ``touched`` is a list, appends the (V',) bool mask of the merged vertices to it.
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
    n_comp, label = connected_components(graph, directed=False)  # labels follow vertex order: compact
    f2 = label[f]
    keep = (f2[:, 0] != f2[:, 1]) & (f2[:, 1] != f2[:, 2]) & (f2[:, 2] != f2[:, 0])
    count = np.bincount(label, minlength=n_comp)
    pos = np.zeros((n_comp, 3))
    np.add.at(pos, label[count[label] > 1], v[count[label] > 1].astype(np.float64))
    single = count[label] == 1
    pos[label[single]] = v[single]
    merged = count > 1
    pos[merged] /= count[merged, None]
    f2 = f2[keep]
    near = merged[f2].any(axis=1)  # only faces on a merged vertex can have folded onto each other
    f2 = np.concatenate([f2[~near], _drop_opposite_pairs(f2[near])])
    used = np.zeros(n_comp, bool)
    used[f2.ravel()] = True
    if not used.all():  # a vertex left with no face: renumber
        new = np.cumsum(used) - 1
        pos, f2, merged = pos[used], new[f2], merged[used]
    if touched is not None:
        touched.append(merged)
    return pos.astype(np.float32), f2.astype(np.uint32), int((~keep).sum())


def _drop_opposite_pairs(f: np.ndarray) -> np.ndarray:
    """Remove pairs of faces on the same three vertices (a collapse can fold two faces onto each other)."""
    key = np.sort(f, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    dup = cnt[inv.ravel()] > 1
    return f[~dup] if dup.any() else f


def closed_and_oriented(f: np.ndarray, n_verts: int) -> tuple[bool, bool]:
    """(closed: every undirected edge in exactly two faces, oriented: and those two run opposite ways)."""
    f = np.asarray(f, dtype=np.int64)
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    und = np.sort(np.minimum(d[:, 0], d[:, 1]) * n_verts + np.maximum(d[:, 0], d[:, 1]))
    starts = np.r_[True, und[1:] != und[:-1]]
    counts = np.diff(np.r_[np.flatnonzero(starts), len(und)])
    del und
    closed = bool(np.all(counts == 2))
    return closed, closed and is_closed_oriented(f, n_verts)


def is_closed_oriented_near(f: np.ndarray, n_verts: int, changed: np.ndarray) -> bool:
    """``is_closed_oriented`` for a mesh that was closed and oriented before the vertices flagged in
    ``changed`` (V,) bool were merged: only half-edges at those vertices can have lost their partner, and all
    of them lie in faces on a changed vertex, so only those faces are checked."""
    f = np.asarray(f, dtype=np.int64)
    ft = f[changed[f].any(axis=1)]
    d = np.concatenate([ft[:, [0, 1]], ft[:, [1, 2]], ft[:, [2, 0]]])
    return _half_edges_paired(d[changed[d].any(axis=1)], n_verts)


def is_closed_oriented(f: np.ndarray, n_verts: int) -> bool:
    """Every edge shared by exactly two faces, in opposite directions (closed, consistently wound)."""
    f = f.astype(np.int64)
    return _half_edges_paired(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), n_verts)


def _half_edges_paired(d: np.ndarray, n_verts: int) -> bool:
    """Half-edges d (E, 2): each unique and matched by its reverse."""
    key = d[:, 0] * n_verts + d[:, 1]
    rev = d[:, 1] * n_verts + d[:, 0]
    key.sort()
    if (np.diff(key) == 0).any():
        return False
    pos = np.searchsorted(key, rev)
    return bool(np.all(pos < len(key)) and np.all(key[np.minimum(pos, len(key) - 1)] == rev))


def signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Volume (mm^3) enclosed by a closed oriented mesh (divergence theorem)."""
    a, b, c = (v[f[:, i]].astype(np.float64) for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
