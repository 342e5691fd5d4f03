"""The simulated lens is not the estimator's template: per-antenna beam errors with the chamber's own scatter.

A printed lens with its FPC elements differs from any smooth template: the authors' chamber sweep scatters around
the best smooth fit by 4.7 dB RMS, and the scatter is correlated over tens of degrees (a lens and its mount, not
noise). :func:`chamber_scatter` measures that from the sweep: the correlated part of the residual variance (the
nugget at zero separation is the chamber's own packet-to-packet noise, which the world's fading already draws)
and its angular scale (an exponential correlation exp(-angle / corr) fitted to the within-antenna variogram).

:func:`error_field` draws one static smooth error per antenna over all directions with those statistics (random
Fourier features of the exponential kernel, whose spectral density in 3-D is a multivariate Cauchy), so the
world's beam is the template plus a lens-specific error the estimator does not know. Seeded: one world, one lens.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def chamber_scatter(sheet_path: str | Path, max_sep_deg: float = 60.0, step_deg: float = 10.0) -> dict:
    """Residual statistics of a chamber sweep around its smooth fit (:func:`wi2sar.template.chamber.fit_chamber`):
    rms_db (all of it), nugget_fraction (uncorrelated share), correlated_db (std of the correlated part) and
    corr_deg (the exponential correlation length of that part, least squares on the binned variogram)."""
    from wi2sar.template.chamber import chamber_samples, evaluate_fit, fit_chamber, load_chamber

    sw = load_chamber(sheet_path)
    s = chamber_samples(sw)
    fit = fit_chamber(sw)
    res = s.rss_dbm - evaluate_fit(fit, s.theta_rad, s.phi_rad) - fit.offsets_db[s.column]
    var = float(np.mean(res**2))
    th, ph = s.theta_rad, s.phi_rad
    u = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    edges = np.arange(0.0, max_sep_deg + 1e-9, step_deg)
    cov = np.zeros(len(edges) - 1)
    for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        acc = []
        for c in np.unique(s.column):
            idx = np.where(s.column == c)[0]
            a = np.degrees(np.arccos(np.clip(u[idx] @ u[idx].T, -1.0, 1.0)))
            i, j = np.where((a > lo) & (a <= hi) & np.triu(np.ones_like(a, bool), 1))
            acc.append(res[idx[i]] * res[idx[j]])
        cov[b] = float(np.mean(np.concatenate(acc))) / var
    mid = 0.5 * (edges[:-1] + edges[1:])
    best = None
    for corr in np.arange(5.0, 120.0, 0.5):  # rho(d) = s exp(-d / corr): s and corr by least squares
        basis = np.exp(-mid / corr)
        share = float(np.clip(basis @ cov / (basis @ basis), 0.0, 1.0))
        sse = float(np.sum((cov - share * basis) ** 2))
        if best is None or sse < best[0]:
            best = (sse, corr, share)
    _, corr, share = best
    return {"rms_db": float(np.sqrt(var)), "nugget_fraction": 1.0 - share,
            "correlated_db": float(np.sqrt(var * share)), "corr_deg": float(corr), "samples": int(res.size),
            "variogram": [{"sep_deg": float(m), "correlation": round(float(c), 4)} for m, c in zip(mid, cov,
                                                                                                    strict=True)]}


def error_field(dirs_lens: np.ndarray, n_antennas: int, std_db: float, corr_deg: float, seed: int,
                features: int = 512) -> np.ndarray:
    """Static beam errors (..., N) dB at lens-frame directions dirs_lens (..., 3): one smooth random field per
    antenna, zero mean, std ``std_db``, correlation exp(-chord / corr) (chord ~ angle below ~60 deg)."""
    if std_db <= 0:
        return np.zeros(np.shape(dirs_lens)[:-1] + (n_antennas,))
    rng = np.random.default_rng([int(seed), 0x1E45])
    length = np.radians(corr_deg)
    z = rng.normal(size=(n_antennas, features, 3))
    k = z / (length * np.abs(rng.normal(size=(n_antennas, features, 1))))  # multivariate Cauchy / length
    phase = rng.uniform(0.0, 2 * np.pi, (n_antennas, features))
    flat = np.asarray(dirs_lens, float).reshape(-1, 3)
    kk, ph = k.reshape(-1, 3).T, phase.reshape(-1)
    out = np.empty((flat.shape[0], n_antennas))
    rows = 32  # (32, N x features) at a time, into buffers made once: 2.6 MB, in cache (128 rows ran 2x slower)
    arg, arg32 = np.empty((rows, kk.shape[1])), np.empty((rows, kk.shape[1]), np.float32)
    for s in range(0, flat.shape[0], rows):
        m = min(rows, flat.shape[0] - s)
        a, c = arg[:m], arg32[:m]
        np.matmul(flat[s:s + m], kk, out=a)
        a += ph
        # the cosine in float32 (SIMD: 10x faster than float64; 4e-4 dB off the float64 field, whose std is ~3 dB)
        c[...] = a
        np.cos(c, out=c)
        out[s:s + m] = c.reshape(-1, n_antennas, features).sum(axis=-1, dtype=np.float64)
    return (std_db * np.sqrt(2.0 / features) * out).reshape(np.shape(dirs_lens)[:-1] + (n_antennas,))


__all__ = ["chamber_scatter", "error_field"]
