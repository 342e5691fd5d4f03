"""Fit the channel model (:mod:`wi2sar.sim.channel`) to the artifact's lens-effectiveness data (Fig. 10).

Two linear least-squares problems (``numpy.linalg.lstsq``):

1. Ground test (Fig. 10b, ``fig10_rss_gain_ground.csv``):
   ``rss - P_tx = -pl_1m - 10 n log10(d) + G * lens`` over the points flagged ``used_for_fit``.
2. Aerial working ranges (Fig. 10c, ``fig10_vdm_working_range.csv``, one band): at the working range the
   best-chain RSS equals the sensitivity: ``P_phone - pl_air - 10 n_air log10(r) + G * lens - L * nlos = S``,
   with G from (1); unknowns ``pl_air, n_air, L`` (L: NLoS excess, turned into a Weissberger foliage depth).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wi2sar.errors import UserError
from wi2sar.sim.channel import ChannelParams, weissberger_depth_m

PHONE_TX_DBM = 15.0  # nominal phone transmit power behind the aerial intercept (absorbed by pl_air)
SENSITIVITY_DBM = -92.0  # the artifact's floor (the 2024 logs write -92 where nothing was heard)


class GroundFit(NamedTuple):
    pl_1m_db: float
    exponent: float
    lens_gain_db: float
    rms_db: float
    n_points: int
    distance_m: np.ndarray
    tx_dbm: np.ndarray
    lens: np.ndarray
    rss_dbm: np.ndarray
    lost: list  # (distance, tx, lens) rows flagged "signal lost"


class AirFit(NamedTuple):
    freq_ghz: float
    air_pl_1m_db: float
    air_exponent: float
    nlos_excess_db: float
    foliage_depth_m: float
    rms_log_ratio: float  # rms of log(predicted/measured range)
    measured: dict  # (scenario, lens) -> range m
    predicted: dict


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        raise UserError(f"{path}: artifact table not found")
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def fit_ground(folder: str | Path) -> GroundFit:
    rows = _read(Path(folder) / "fig10_rss_gain_ground.csv")
    used = [r for r in rows if r["used_for_fit"].strip() == "1"]
    lost = [(float(r["distance_m"]), float(r["tx_power_dbm"]), r["lens"]) for r in rows
            if r["used_for_fit"].strip() != "1"]
    d = np.array([float(r["distance_m"]) for r in used])
    p = np.array([float(r["tx_power_dbm"]) for r in used])
    lens = np.array([r["lens"] == "with_ll" for r in used], float)
    y = np.array([float(r["rssi_dbm"]) for r in used])
    a = np.stack([-np.ones_like(d), -10 * np.log10(d), lens], axis=1)
    sol, *_ = np.linalg.lstsq(a, y - p, rcond=None)
    rms = float(np.sqrt(np.mean((a @ sol - (y - p)) ** 2)))
    return GroundFit(float(sol[0]), float(sol[1]), float(sol[2]), rms, len(used), d, p, lens, y, lost)


def fit_air(folder: str | Path, lens_gain_db: float, freq_ghz: float = 5.0) -> AirFit:
    rows = [r for r in _read(Path(folder) / "fig10_vdm_working_range.csv")
            if abs(float(r["frequency_ghz"]) - freq_ghz) < 1e-6]
    if len(rows) < 3:
        raise UserError(f"{folder}: fewer than 3 working ranges at {freq_ghz} GHz")
    r = np.array([float(x["working_range_m"]) for x in rows])
    lens = np.array([x["lens"] == "with_ll" for x in rows], float)
    nlos = np.array([x["scenario"].upper() == "NLOS" for x in rows], float)
    a = np.stack([-np.ones_like(r), -10 * np.log10(r), -nlos], axis=1)
    b = SENSITIVITY_DBM - PHONE_TX_DBM - lens_gain_db * lens
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    pl, n, excess = (float(v) for v in sol)
    pred = 10 ** ((PHONE_TX_DBM - pl + lens_gain_db * lens - excess * nlos - SENSITIVITY_DBM) / (10 * n))
    key = [(x["scenario"], x["lens"]) for x in rows]
    return AirFit(freq_ghz, pl, n, excess, float(weissberger_depth_m(freq_ghz * 1e9, excess)),
                  float(np.sqrt(np.mean(np.log(pred / r) ** 2))),
                  dict(zip(key, r.tolist(), strict=True)), dict(zip(key, pred.tolist(), strict=True)))


def fitted_params(folder: str | Path) -> ChannelParams:
    g = fit_ground(folder)
    a = fit_air(folder, g.lens_gain_db)
    return ChannelParams()._replace(pl_1m_db=g.pl_1m_db, exponent=g.exponent, lens_gain_db=g.lens_gain_db,
                                    air_exponent=a.air_exponent, air_pl_1m_db=a.air_pl_1m_db)


__all__ = ["GroundFit", "AirFit", "fit_ground", "fit_air", "fitted_params", "PHONE_TX_DBM", "SENSITIVITY_DBM"]
