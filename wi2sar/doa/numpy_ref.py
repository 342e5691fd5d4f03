"""Plain-NumPy implementation of the same search as :mod:`wi2sar.doa.estimator` (benchmark baseline and
an independent check): masked de-meaned correlation over the grid table (same variance floor and clip),
the optional cone around the valid antennas' power centroid, first-index argmax, and the same coarse-to-fine
3 x 3 tangent-plane pattern search (with the final quadratic step) on the same template lookup (the
axisymmetric z-cubic where the table has one, else the Catmull-Rom (theta, phi) lookup), the same few-antenna
fallback. Written independently of the jitted code, with NumPy's own reductions.
"""

from __future__ import annotations

import numpy as np

VAR_FLOOR_DB2 = 0.01  # = wi2sar.doa.estimator.GAIN_VAR_FLOOR_DB2 (restated: this module must not import jax)


def _cr(f):
    f2, f3 = f * f, f * f * f
    return 0.5 * np.stack([-f3 + 2 * f2 - f, 3 * f3 - 5 * f2 + 2, -3 * f3 + 4 * f2 + f, f3 - f2], axis=-1)


def gains(gain_db: np.ndarray, dtheta: float, frames: np.ndarray, u: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`wi2sar.template.lookup.gains_db` (padded table (P, K+4), frames (N, 3, 3), u (M, 3))."""
    c = np.einsum("nij,mj->mni", frames, u)
    x, y, z = c[..., 0], c[..., 1], c[..., 2]
    theta = np.arctan2(np.sqrt(x * x + y * y), z)
    p, kp = gain_db.shape
    t = theta / dtheta
    i = np.clip(np.floor(t), 0, kp - 5)
    wt = _cr(t - i)
    cols = i.astype(int)[..., None] + np.arange(4)
    if p == 1:
        return np.sum(wt * gain_db[0][cols], axis=-1)
    s = np.mod(np.arctan2(y, x), 2 * np.pi) * (p / (2 * np.pi))
    j = np.floor(s)
    wp = _cr(s - j)
    rows = np.mod(j.astype(int)[..., None] + np.arange(-1, 3), p)
    return np.einsum("...a,...ab,...b->...", wp, gain_db[rows[..., :, None], cols[..., None, :]], wt)


def zgains(zcoef: np.ndarray, dz: float, look: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The axisymmetric z-cubic lookup (table.zcoef (KZ, 4), step dz) for look dirs (N, 3), u (M, 3) -> (M, N)."""
    t = (u @ look.T + 1.0) / dz
    i = np.clip(np.floor(t), 0, zcoef.shape[0] - 1)
    f = t - i
    c = zcoef[i.astype(int)]
    return c[..., 0] + f * (c[..., 1] + f * (c[..., 2] + f * c[..., 3]))


def _rho(num, var, n):
    return np.clip(num / np.sqrt(np.maximum(var, VAR_FLOOR_DB2 * max(n, 1.0))), -1.0, 1.0)


def correlation(g: np.ndarray, y: np.ndarray, mask: np.ndarray, g2: np.ndarray | None = None) -> np.ndarray:
    """Masked de-meaned correlation of rows of g (G, N) with y (N,) -> (G,), floored and clipped to [-1, 1]."""
    m = mask.astype(g.dtype)
    n = m.sum()
    y0 = np.where(mask, y, 0.0)
    yc = m * (y0 - y0.sum() / max(n, 1.0))
    yn = yc / max(np.linalg.norm(yc), 1e-6)
    s1 = g @ m
    var = (g * g if g2 is None else g2) @ m - s1 * s1 / max(n, 1.0)
    return _rho(g @ yn, var, n)


def centroid(look: np.ndarray, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Power-weighted mean of the valid antennas' look directions (N, 3) (z clipped >= 0) -> (3,)."""
    top = np.max(np.where(mask, y, -1e3))
    w = np.where(mask, 10.0 ** ((np.where(mask, y, top) - top) / 10.0), 0.0)
    uf = w @ look
    uf[2] = max(uf[2], 0.0)
    return uf / max(np.linalg.norm(uf), 1e-9)


def _patch(u0, step, half=1):
    ref = np.array([1.0, 0, 0]) if abs(u0[2]) > 0.9 else np.array([0, 0, 1.0])
    t1 = np.cross(ref, u0)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(u0, t1)
    k = np.arange(-half, half + 1) * step
    a, b = np.meshgrid(k, k)
    p = u0 + np.tan(a.ravel())[:, None] * t1 + np.tan(b.ravel())[:, None] * t2
    p[:, 2] = np.maximum(p[:, 2], 0.0)
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def _quadratic(u0, cand, sc, step):
    s = sc.reshape(3, 3)
    ga, gb = (s[1, 2] - s[1, 0]) / 2, (s[2, 1] - s[0, 1]) / 2
    haa, hbb = s[1, 2] - 2 * s[1, 1] + s[1, 0], s[2, 1] - 2 * s[1, 1] + s[0, 1]
    hab = (s[2, 2] - s[2, 0] - s[0, 2] + s[0, 0]) / 4
    det = haa * hbb - hab * hab
    if not (haa < 0 and det > 0):
        return None
    da, db = -(hbb * ga - hab * gb) / det, -(haa * gb - hab * ga) / det
    if abs(da) > 1 or abs(db) > 1:
        return None
    ta, tb = (cand[5] - u0) / np.tan(step), (cand[7] - u0) / np.tan(step)
    uq = u0 + np.tan(step * da) * ta + np.tan(step * db) * tb
    uq[2] = max(uq[2], 0.0)
    return uq / np.linalg.norm(uq), s[1, 1] + 0.5 * (ga * da + gb * db)


class NumpyEstimator:
    """Holds numpy copies of a :class:`wi2sar.doa.estimator.GridTable`; ``estimate`` one snapshot,
    ``estimate_batch`` many (grid scores as one matrix product, refinement per snapshot).
    cone_deg: as :func:`wi2sar.doa.estimator.estimate` (None: the whole hemisphere)."""

    def __init__(self, table, levels: int = 3, dtype=np.float32, cone_deg: float | None = None):
        self.dirs = np.asarray(table.dirs, dtype)
        self.g = np.asarray(table.gains, dtype)
        self.g2 = self.g * self.g
        self.frames = np.asarray(table.frames, dtype)
        self.look = np.ascontiguousarray(self.frames[:, 2])
        self.tpl = np.asarray(table.tpl.gain_db, dtype)
        self.dtheta = float(table.tpl.dtheta_rad)
        zc = np.asarray(table.zcoef, dtype)
        self.zcoef = zc if zc.ndim == 2 else None
        self.dz = float(table.dz)
        self.spacing = float(table.spacing_rad)
        self.levels = levels
        self.cos_cone = None if cone_deg is None else float(np.cos(np.radians(cone_deg)))

    def _gains(self, cand):
        if self.zcoef is not None:
            return zgains(self.zcoef, self.dz, self.look, cand)
        return gains(self.tpl, self.dtheta, self.frames, cand)

    def _refine(self, u, peak, y, mask):
        step = self.spacing * 0.5
        for level in range(self.levels):
            cand = _patch(u, step)
            sc = correlation(self._gains(cand), y, mask)
            k = int(np.argmax(sc))
            best_u, best = (cand[k], sc[k]) if sc[k] > peak else (u, peak)
            if level == self.levels - 1:
                q = _quadratic(u, cand, sc, step)
                if q is not None and q[1] >= best:
                    best_u, best = q
            u, peak = best_u, best
            step *= 0.5
        return u, peak

    def _finish(self, sc, y, mask):
        if self.cos_cone is not None:
            sc = np.where(self.dirs @ centroid(self.look, y, mask) >= self.cos_cone, sc, -np.inf)
        k = int(np.argmax(sc))
        n = int(mask.sum())
        if n < 3:  # the jitted estimator's fallback: power centroid (1-2 antennas), NaN (none)
            return (centroid(self.look, y, mask) if n else np.full(3, np.nan)), np.nan
        return self._refine(self.dirs[k], sc[k], y, mask)

    def estimate(self, y: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, float]:
        """(N,) -> (u (3,), peak)."""
        y = y.astype(self.g.dtype)
        return self._finish(correlation(self.g, y, mask, self.g2), y, mask)

    def estimate_batch(self, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(B, N) -> (B, 3)."""
        y = y.astype(self.g.dtype)
        m = mask.astype(self.g.dtype)
        n = m.sum(1, keepdims=True)
        y0 = np.where(mask, y, 0.0)
        yc = m * (y0 - y0.sum(1, keepdims=True) / np.maximum(n, 1.0))
        yn = yc / np.maximum(np.linalg.norm(yc, axis=1, keepdims=True), 1e-6)
        s1 = m @ self.g.T
        var = m @ self.g2.T - s1 * s1 / np.maximum(n, 1.0)
        sc = np.clip((yn @ self.g.T) / np.sqrt(np.maximum(var, VAR_FLOOR_DB2 * np.maximum(n, 1.0))), -1.0, 1.0)
        out = np.empty((y.shape[0], 3))
        for b in range(y.shape[0]):
            out[b] = self._finish(sc[b], y[b], mask[b])[0]
        return out
