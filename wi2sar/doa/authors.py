"""Authors-compatible mode: the released Wi2SAR estimator's behaviour, re-implemented as the baseline.

What it does (../shared/notes/upstream-estimator.md): the naive torus beam map
(:func:`wi2sar.template.chamber.naive_torus_map`, 360 az x 181 el, integer degrees), z-scored and
continued over the pole into a 360 x 360 torus; the snapshot r = rss + 127 (missing -> 0) z-scored and
dropped at each antenna's integer (az, el + 90) cell of a sparse 360 x 360 map; the score map
irfft2(|F(B)|^2 F(R)) (their two FFT passes equal the map convolved with the template's
autocorrelation); elevations 0..90 only; argmax; integer degrees out. Plus their real-time five-sample
smoothing (:func:`smooth_sequence`). Plain NumPy on purpose: it is the reference we benchmark against.

Checked against their flight logs (the ``azimuth``/``elevation`` columns of the shared subset): the
2024-08-29 and 2024-09-03 collections log the per-packet estimate of the logged rssi_1..10 (no smoothing;
2024-09-03: 97 % exact), the 2024-09-16 and 2025-07-09 collections the estimate of the five-sample smoothed
values (95 % exact, 100 % within 2 deg, where the previous five packets are all in the log):
:func:`online_smoothing` says which.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

NOISE_DBM = -127.0


class AuthorsModel(NamedTuple):
    """bp_fft: rfft2 of the z-scored 360 x 360 torus template; autocorr_fft: |bp_fft|^2; normalization."""

    bp_fft: np.ndarray
    autocorr_fft: np.ndarray
    normalization: str


def _standardize(a: np.ndarray, method: str) -> np.ndarray:
    a = np.asarray(a, float).copy()
    if method == "z-score":
        s = a.std()
        return a if s == 0 else (a - a.mean()) / s
    if method == "z-score-nonzero":
        m = a != 0
        if not m.any() or a[m].std() == 0:
            return a
        a[m] = (a[m] - a[m].mean()) / a[m].std()
        return a
    if method == "none":
        return a
    from wi2sar.errors import UserError

    raise UserError(f"normalization: expected z-score, z-score-nonzero or none, got {method!r}")


def torus(bp: np.ndarray) -> np.ndarray:
    """(360, 181) az x (el + 90) -> (360, 360): columns 181..359 continue over the pole (az + 180, el mirrored)."""
    inner = np.flip(np.roll(bp[:, 1:-1], 180, axis=0), axis=1)
    return np.concatenate([bp, inner], axis=1)


def authors_model(sheet_path: str | Path, normalization: str = "z-score-nonzero",
                  layout_path: str | Path | None = None) -> AuthorsModel:
    """Build the authors' template from the chamber sheet. normalization: "z-score-nonzero" (their flight
    replay) or "z-score" (their unit test)."""
    from wi2sar.template.chamber import naive_torus_map

    bp = _standardize(naive_torus_map(sheet_path, layout_path), normalization)
    f = np.fft.rfft2(torus(bp))
    return AuthorsModel(f, (f * np.conj(f)).real, normalization)


def _cell_to_azel(i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Torus cell -> (az, el) integer degrees, their mapping (j < 180: el = j - 90; else over the pole)."""
    over = j >= 180
    az = np.where(over, i + 180, i) % 360
    el = np.where(over, 270 - j, j - 90)
    return az, el


def sparse_map(az_deg: np.ndarray, el_deg: np.ndarray, rss_dbm: np.ndarray, normalization: str) -> np.ndarray:
    """(360, 360) map with each antenna's standardized r = rss + 127 at its integer (az, el + 90) cell."""
    r = np.asarray(rss_dbm, float) - NOISE_DBM
    r = np.where(np.isfinite(r) & (r > 0), r, 0.0)
    z = _standardize(r, normalization)
    m = np.zeros((360, 360))
    m[np.asarray(az_deg, int) % 360, np.asarray(el_deg, int) + 90] = z
    return m


def score_map(model: AuthorsModel, measured: np.ndarray, two_step: bool = True) -> np.ndarray:
    """(360, 360) score. two_step: their path (conv with B, then xcorr with B, 4 FFTs); else one pass
    with the precomputed autocorrelation spectrum (2 FFTs)."""
    if two_step:
        conv = np.fft.irfft2(model.bp_fft * np.fft.rfft2(measured))
        return np.fft.irfft2(np.fft.rfft2(conv) * np.conj(model.bp_fft))
    return np.fft.irfft2(model.autocorr_fft * np.fft.rfft2(measured))


def estimate_authors(model: AuthorsModel, az_deg, el_deg, rss_dbm, two_step: bool = True):
    """One snapshot: antennas' integer look directions (N,) and rss (N,) dBm -> (az_deg, el_deg, peak).

    Body-frame integer degrees, el depression in 0..90, as their code outputs them.
    """
    s = score_map(model, sparse_map(az_deg, el_deg, rss_dbm, model.normalization), two_step)
    s[:, :90] = -np.inf
    s[:, 270:] = -np.inf
    i, j = np.unravel_index(np.argmax(s), s.shape)
    az, el = _cell_to_azel(np.array(i), np.array(j))
    return int(az), int(el), float(s[i, j])


def smooth_sequence(rss_dbm: np.ndarray, window: int = 5) -> np.ndarray:
    """Their real-time smoothing over consecutive snapshots (T, N) dBm -> (T, N) dBm, causal.

    Each antenna's value (missing or not) is replaced by the mean of the non-missing values among its
    previous up to ``window`` readings, excluding the current one (a one-sample lag); the first snapshot
    is kept as is; a value becomes missing (-127) when none of the previous readings is present.
    """
    r = np.asarray(rss_dbm, float) - NOISE_DBM
    r = np.where(np.isfinite(r) & (r > 0), r, 0.0)
    out = r.copy()
    for t in range(1, r.shape[0]):
        buf = r[max(0, t - window):t]
        nz = buf != 0
        cnt = nz.sum(axis=0)
        out[t] = np.where(cnt > 0, (buf * nz).sum(axis=0) / np.maximum(cnt, 1), 0.0)
    return np.where(out > 0, out + NOISE_DBM, NOISE_DBM)


SMOOTHING_FROM = "20240916"  # first collection date whose logged estimate is the smoothed one


def online_smoothing(collection_id: str) -> bool:
    """Whether their flight code smoothed (:func:`smooth_sequence`) before the estimate it logged for this
    collection: False up to 2024-09-03 (per-packet), True from 2024-09-16 (date = the id's 8-digit stamp)."""
    import re

    m = re.search(r"(20\d{6})_\d{6}", collection_id)
    return bool(m) and m.group(1) >= SMOOTHING_FROM


def full_history(block_index: np.ndarray, window: int = 5) -> np.ndarray:
    """(T,) packet indices of a run of consecutive log rows -> (T,) bool: the previous ``window`` packets
    (index - 1 .. index - window) are all rows of the run, so :func:`smooth_sequence` sees their history."""
    b = np.asarray(block_index, int)
    have = set(b.tolist())
    return np.array([all((v - k) in have for k in range(1, window + 1)) for v in b.tolist()], bool)
