"""Plain-NumPy implementation of the same search as :mod:`wi2sar.doa.estimator` (benchmark baseline and
an independent check): masked de-meaned correlation over the grid table, argmax, and the same
coarse-to-fine 3 x 3 tangent-plane pattern search (with the final quadratic step) on the same
Catmull-Rom template lookup.
"""

from __future__ import annotations

import numpy as np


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


def correlation(g: np.ndarray, y: np.ndarray, mask: np.ndarray, g2: np.ndarray | None = None) -> np.ndarray:
    """Masked de-meaned correlation of rows of g (G, N) with y (N,) -> (G,)."""
    m = mask.astype(g.dtype)
    n = max(m.sum(), 1.0)
    y0 = np.where(mask, y, 0.0)
    yc = m * (y0 - y0.sum() / n)
    yn = yc / max(np.linalg.norm(yc), 1e-6)
    s1 = g @ m
    var = (g * g if g2 is None else g2) @ m - s1 * s1 / n
    return (g @ yn) / np.sqrt(np.maximum(var, 1e-6))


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
    ``estimate_batch`` many (grid scores as one matrix product, refinement per snapshot)."""

    def __init__(self, table, levels: int = 3, dtype=np.float32):
        self.dirs = np.asarray(table.dirs, dtype)
        self.g = np.asarray(table.gains, dtype)
        self.g2 = self.g * self.g
        self.frames = np.asarray(table.frames, dtype)
        self.tpl = np.asarray(table.tpl.gain_db, dtype)
        self.dtheta = float(table.tpl.dtheta_rad)
        self.spacing = float(table.spacing_rad)
        self.levels = levels

    def _refine(self, u, peak, y, mask):
        step = self.spacing * 0.5
        for level in range(self.levels):
            cand = _patch(u, step)
            sc = correlation(gains(self.tpl, self.dtheta, self.frames, cand), y, mask)
            k = int(np.argmax(sc))
            best_u, best = (cand[k], sc[k]) if sc[k] > peak else (u, peak)
            if level == self.levels - 1:
                q = _quadratic(u, cand, sc, step)
                if q is not None and q[1] >= best:
                    best_u, best = q
            u, peak = best_u, best
            step *= 0.5
        return u, peak

    def estimate(self, y: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, float]:
        """(N,) -> (u (3,), peak)."""
        sc = correlation(self.g, y.astype(self.g.dtype), mask, self.g2)
        k = int(np.argmax(sc))
        return self._refine(self.dirs[k], sc[k], y, mask)

    def estimate_batch(self, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(B, N) -> (B, 3)."""
        m = mask.astype(self.g.dtype)
        n = np.maximum(m.sum(1, keepdims=True), 1.0)
        y0 = np.where(mask, y, 0.0).astype(self.g.dtype)
        yc = m * (y0 - y0.sum(1, keepdims=True) / n)
        yn = yc / np.maximum(np.linalg.norm(yc, axis=1, keepdims=True), 1e-6)
        s1 = m @ self.g.T
        var = m @ self.g2.T - s1 * s1 / n
        sc = (yn @ self.g.T) / np.sqrt(np.maximum(var, 1e-6))
        k = np.argmax(sc, axis=1)
        out = np.empty((y.shape[0], 3))
        for b in range(y.shape[0]):
            out[b] = self._refine(self.dirs[k[b]], sc[b, k[b]], y[b], mask[b])[0]
        return out
