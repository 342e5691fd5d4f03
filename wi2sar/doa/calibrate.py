"""Templates and per-antenna gain offsets fitted on snapshots with known directions (flight logs with GPS
truth, or a turntable), by linear least squares:

    y_ri = B(theta_ri) + o_a(r,i) + c_r + noise,

B an axisymmetric cubic B-spline in theta (smoothness-penalised), o_a a gain offset per antenna id (chain
and placement; sum fixed to 0), c_r a free level per snapshot (transmit power and path loss). Only valid
readings enter (missing/censored ones are left out). On the shared flight subset, held out by whole
collection_id, such a template lifts the correlation estimator well above the chamber template; fit it
on training collections only. Hand-built design matrix: the model is linear, numpy.linalg.lstsq solves it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wi2sar.template.format import Template


class SnapshotFit(NamedTuple):
    """template: relative dB (peak 0); offsets_db: (K,) per antenna id; rms_db: residual RMS; n_readings."""

    template: Template
    offsets_db: np.ndarray
    rms_db: float
    n_readings: int


def fit_template_from_snapshots(rss_dbm: np.ndarray, mask: np.ndarray, look_dirs: np.ndarray, u: np.ndarray,
                                antenna_id: np.ndarray | None = None, knot_step_deg: float = 15.0,
                                smooth: float = 3.0, min_valid: int = 3) -> SnapshotFit:
    """Fit B(theta) and antenna offsets.

    rss_dbm, mask: (R, N); look_dirs: (N, 3) or (R, N, 3) unit look directions in the frame of u;
    u: (R, 3) true incident directions; antenna_id: (R, N) ints naming each reading's antenna for the
    offsets (default: column index); rows with fewer than ``min_valid`` readings are skipped.
    """
    from wi2sar.template.chamber import _bspline_basis

    rss = np.asarray(rss_dbm, float)
    mask = np.asarray(mask, bool) & np.isfinite(rss)
    r_, n_ = rss.shape
    d = np.broadcast_to(np.asarray(look_dirs, float), (r_, n_, 3))
    ids = np.broadcast_to(np.arange(n_), (r_, n_)) if antenna_id is None else np.asarray(antenna_id, int)
    keep = mask.sum(1) >= min_valid
    rows, cols = np.nonzero(mask & keep[:, None])
    theta = np.degrees(np.arccos(np.clip(np.einsum("mk,mk->m", d[rows, cols], np.asarray(u, float)[rows]), -1, 1)))
    used_rows, row_ix = np.unique(rows, return_inverse=True)
    used_ids, id_ix = np.unique(ids[rows, cols], return_inverse=True)
    bas = _bspline_basis(theta, knot_step_deg)
    nb, no, nr = bas.shape[1], used_ids.size, used_rows.size
    m = rows.size
    x = np.zeros((m, nb + no + nr))
    x[:, :nb] = bas
    x[np.arange(m), nb + id_ix] = 1.0
    x[np.arange(m), nb + no + row_ix] = 1.0
    d2 = np.diff(np.eye(nb), 2, axis=0) * np.sqrt(smooth)
    pen = np.zeros((d2.shape[0] + 1, x.shape[1]))
    pen[:-1, :nb] = d2
    pen[-1, nb:nb + no] = 10.0
    y = rss[rows, cols]
    sol = np.linalg.lstsq(np.vstack([x, pen]), np.concatenate([y, np.zeros(len(pen))]), rcond=None)[0]
    res = y - x @ sol
    th = np.arange(0.0, 181.0)
    g = _bspline_basis(th, knot_step_deg) @ sol[:nb]
    offsets = np.zeros(int(ids.max()) + 1)
    offsets[used_ids] = sol[nb:nb + no]
    meta = {"source": "measured", "peak_db": 0.0,
            "provenance": {"fit": "axisymmetric B-spline + antenna offsets + per-snapshot level, least squares",
                           "knot_step_deg": knot_step_deg, "smooth": smooth, "snapshots": int(nr),
                           "readings": int(m), "residual_rms_db": round(float(np.sqrt(np.mean(res ** 2))), 3)}}
    return SnapshotFit(Template(th, np.array([0.0]), (g - g.max())[None], meta), offsets,
                       float(np.sqrt(np.mean(res ** 2))), int(m))
