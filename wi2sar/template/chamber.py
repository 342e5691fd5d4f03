"""Measured templates from the authors' anechoic-chamber sweep (``algorithm/data/case5-3d/sheet.tsv``).

The sweep: 19 "virtual" antennas at look directions az 0, el -90..90 in 10 deg steps (7 columns on the
base mount, plus the ``_10``/``_20`` columns of the lens remounted 10 and 20 deg lower; look directions
from the ``layout.yaml`` beside the sheet), incident azimuth 0..360 (10 deg) at elevation 0, plus one
reading per antenna at the antipode of its look direction, (az + 180, -el). Cells <= -92 dBm are the
receiver floor: in this sheet every such cell belongs to a column not being measured in that row, so
they are dropped (censored), never used as values.

Spherical treatment: every reading is a sample of B at the incident direction expressed in the
antenna's local frame, (theta, phi) per docs/conventions.md -- not at the naive (az, el) difference.

Calibration. The authors subtract each antenna's reading at (az + 180, -el). That direction is the
element's own side of the lens: the wave reaches the element without passing through the lens, so the
reading is B(theta = 180 deg) + c_j (c_j: that chain's gain), not c_j alone; subtracting it forces
B(180) = 0 for every antenna from one noisy sample. What is physically right: the per-column chain
offsets c_j are nuisance parameters, fitted jointly with B by least squares over *all* samples, and the
antipodal reading enters as an ordinary theta = 180 sample (``calibration="joint"``, the default).
``"back"`` reproduces the authors' subtraction, ``"none"`` assumes equal chains.

Fit: B(theta, phi) = a(theta) + b(theta) sin(theta) cos(phi) + c(theta) sin^2(theta) cos(2 phi), with a,
b, c cubic B-splines in theta (smoothness-penalised); the sin factors keep B smooth on the sphere at
the poles. Only cos terms: the sweep cannot tell the turntable's handedness, and the lens and mount are
mirror-symmetric about the antenna's vertical plane. phi = 0 is the up side of the antenna (e1).

Residuals (722 readings): axisymmetric 4.66 dB RMS (5.1 in the main lobe, theta < 60 deg), with
cos(phi), cos(2 phi) terms 4.38 (4.57); the authors' back calibration 4.94 (5.38), no calibration 5.11.
The default is axisymmetric: on the real flights the phi terms (fitted to one chamber mount) make the
single-packet correlation worse (median PR 0.897 vs 0.921 on the shared subset).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wi2sar.errors import UserError
from wi2sar.frames import dir_from_azel
from wi2sar.template.format import Template

FLOOR_DBM = -92.0


class ChamberSweep(NamedTuple):
    """One chamber sheet. R rows (incident directions), C columns (antennas).

    inc_az_deg, inc_el_deg: (R,) incident direction (az CCW from nose, el depression), degrees;
    tags: (C,) column tags; look_az_deg, look_el_deg: (C,) antenna look directions, degrees;
    rss_dbm: (R, C) readings, NaN where at/below the floor (not measured / censored); floor_dbm.
    """

    inc_az_deg: np.ndarray
    inc_el_deg: np.ndarray
    tags: tuple[str, ...]
    look_az_deg: np.ndarray
    look_el_deg: np.ndarray
    rss_dbm: np.ndarray
    raw_dbm: np.ndarray
    floor_dbm: float


class ChamberSamples(NamedTuple):
    """Valid readings of a sweep as samples of B in the antenna frame. All (M,).

    theta_rad, phi_rad: local angles; rss_dbm: reading; column: index of the antenna column;
    back: True for the antipodal (az + 180, -el) calibration readings.
    """

    theta_rad: np.ndarray
    phi_rad: np.ndarray
    rss_dbm: np.ndarray
    column: np.ndarray
    back: np.ndarray


def _read_tag_dirs(path: Path) -> dict[str, tuple[float, float]]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise UserError(f"{path}: cannot read layout ({exc})") from None
    if not isinstance(data, list):
        raise UserError(f"{path}: expected a YAML list of loc_tag/azimuth/elevation entries")
    out = {}
    for e in data:
        if isinstance(e, dict) and "loc_tag" in e and e.get("azimuth", -999) != -999:
            out[str(e["loc_tag"])] = (float(e["azimuth"]), float(e["elevation"]))
    return out


def load_chamber(path: str | Path, layout_path: str | Path | None = None, floor_dbm: float = FLOOR_DBM
                 ) -> ChamberSweep:
    """Read a chamber sheet (TSV: A, E, then one dBm column per antenna tag) and its tag directions.

    layout_path: YAML with the tags' look directions (default: ``layout.yaml`` beside the sheet).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: chamber sheet not found")
    rows = list(csv.reader(path.read_text().splitlines(), delimiter="\t"))
    if len(rows) < 2 or rows[0][:2] != ["A", "E"]:
        raise UserError(f"{path}: expected a TSV header starting with A<TAB>E then antenna tags")
    tags = tuple(rows[0][2:])
    try:
        body = np.array([[float(x) for x in r] for r in rows[1:] if r], float)
    except ValueError:
        raise UserError(f"{path}: every cell must be a number (degrees, dBm)") from None
    if body.shape[1] != len(tags) + 2:
        raise UserError(f"{path}: rows must have {len(tags) + 2} cells")
    lp = Path(layout_path) if layout_path else path.with_name("layout.yaml")
    if not lp.is_file():
        raise UserError(f"{lp}: layout with the sheet's tag directions not found")
    dirs = _read_tag_dirs(lp)
    missing = [t for t in tags if t not in dirs]
    if missing:
        raise UserError(f"{lp}: no look direction for tag(s) {', '.join(missing)}")
    raw = body[:, 2:]
    rss = np.where(raw <= floor_dbm, np.nan, raw)
    return ChamberSweep(np.mod(body[:, 0], 360.0), body[:, 1], tags,
                        np.array([dirs[t][0] for t in tags]), np.array([dirs[t][1] for t in tags]),
                        rss, raw, float(floor_dbm))


def chamber_samples(sweep: ChamberSweep) -> ChamberSamples:
    """Map every valid reading to (theta, phi) in its antenna's frame (docs/conventions.md)."""
    from wi2sar.template.lookup import antenna_frames, local_angles

    d = dir_from_azel(np.radians(sweep.look_az_deg), np.radians(sweep.look_el_deg))  # (C, 3)
    u = dir_from_azel(np.radians(sweep.inc_az_deg), np.radians(sweep.inc_el_deg))  # (R, 3)
    theta, phi = (np.asarray(a) for a in local_angles(np.asarray(antenna_frames(d)), u))  # (R, C)
    r, c = np.nonzero(np.isfinite(sweep.rss_dbm))
    back = np.cos(theta[r, c]) < -0.999
    return ChamberSamples(theta[r, c], phi[r, c], sweep.rss_dbm[r, c], c, back)


def _bspline_basis(x_deg: np.ndarray, knot_step_deg: float) -> np.ndarray:
    """Cubic B-spline basis on [0, 180] with uniform knots; (M,) -> (M, K)."""
    from scipy.interpolate import BSpline

    inner = np.arange(0.0, 180.0 + 1e-9, knot_step_deg)
    t = np.concatenate([[0.0] * 3, inner, [180.0] * 3])
    k = len(t) - 4
    return np.stack([BSpline(t, np.eye(k)[i], 3, extrapolate=False)(np.clip(x_deg, 0, 180)) for i in range(k)],
                    axis=-1)


class ChamberFit(NamedTuple):
    """Result of :func:`fit_chamber`. coef: spline coefficients (harmonics, K); offsets_db: (C,) chain offsets;
    residual_db: (M,) per sample; rms_db / rms_main_lobe_db (theta < 60 deg); n_samples."""

    coef: np.ndarray
    offsets_db: np.ndarray
    residual_db: np.ndarray
    rms_db: float
    rms_main_lobe_db: float
    knot_step_deg: float
    harmonics: int
    calibration: str


def _design(theta_rad, phi_rad, knot_step_deg, harmonics):
    bas = _bspline_basis(np.degrees(theta_rad), knot_step_deg)
    cols = [bas]
    for m in range(1, harmonics + 1):
        cols.append(bas * (np.sin(theta_rad) ** m * np.cos(m * phi_rad))[:, None])
    return np.concatenate(cols, axis=1), bas.shape[1]


def fit_chamber(sweep: ChamberSweep, harmonics: int = 0, calibration: str = "joint", knot_step_deg: float = 15.0,
                smooth: float = 1.0) -> ChamberFit:
    """Least-squares fit of the smooth template model to the sweep (see module docstring).

    harmonics: 0 = axisymmetric, 1 adds cos(phi), 2 adds cos(2 phi);
    calibration: "joint" (chain offsets fitted), "back" (authors: subtract the antipodal reading), "none".
    """
    if calibration not in ("joint", "back", "none"):
        raise UserError(f"calibration: expected joint, back or none, got {calibration!r}")
    s = chamber_samples(sweep)
    y = s.rss_dbm.copy()
    ncol = len(sweep.tags)
    if calibration == "back":
        ref = np.full(ncol, np.nan)
        ref[s.column[s.back]] = y[s.back]
        if np.any(np.isnan(ref)):
            raise UserError("calibration 'back': a column has no antipodal reading")
        y = y - ref[s.column]
    a, k = _design(s.theta_rad, s.phi_rad, knot_step_deg, harmonics)
    if calibration == "joint":
        onehot = np.zeros((y.size, ncol))
        onehot[np.arange(y.size), s.column] = 1.0
        a = np.concatenate([a, onehot], axis=1)
    nb = k * (harmonics + 1)
    # penalties: second differences of every spline block; sum of offsets = 0 (fixes the common level)
    d2 = np.diff(np.eye(k), 2, axis=0)
    pen = np.zeros((d2.shape[0] * (harmonics + 1) + 1, a.shape[1]))
    for m in range(harmonics + 1):
        pen[m * d2.shape[0]:(m + 1) * d2.shape[0], m * k:(m + 1) * k] = np.sqrt(smooth) * d2
    if calibration == "joint":
        pen[-1, nb:] = 10.0
    sol, *_ = np.linalg.lstsq(np.concatenate([a, pen]), np.concatenate([y, np.zeros(len(pen))]), rcond=None)
    res = y - a @ sol
    main = s.theta_rad < np.radians(60)
    offsets = sol[nb:] if calibration == "joint" else np.zeros(ncol)
    rms, rms_main = float(np.sqrt(np.mean(res ** 2))), float(np.sqrt(np.mean(res[main] ** 2)))
    return ChamberFit(sol[:nb], offsets, res, rms, rms_main, knot_step_deg, harmonics, calibration)


def evaluate_fit(fit: ChamberFit, theta_rad: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """Fitted B(theta, phi), dB (same level as the readings, chain offsets removed); broadcasting arrays."""
    theta_rad, phi_rad = np.broadcast_arrays(np.asarray(theta_rad, float), np.asarray(phi_rad, float))
    a, _ = _design(theta_rad.ravel(), phi_rad.ravel(), fit.knot_step_deg, fit.harmonics)
    return (a @ fit.coef).reshape(theta_rad.shape)


def template_from_chamber(path: str | Path, harmonics: int = 0, calibration: str = "joint",
                          knot_step_deg: float = 15.0, smooth: float = 1.0, dtheta_deg: float = 1.0,
                          dphi_deg: float = 5.0, layout_path: str | Path | None = None) -> Template:
    """Measured :class:`Template` (relative dB, peak 0 dB) from a chamber sheet; fit residual in ``meta``."""
    sweep = load_chamber(path, layout_path)
    fit = fit_chamber(sweep, harmonics, calibration, knot_step_deg, smooth)
    theta = np.arange(0.0, 180.0 + 1e-9, dtheta_deg)
    phi = np.array([0.0]) if harmonics == 0 else np.arange(0.0, 360.0 - 1e-9, dphi_deg)
    g = evaluate_fit(fit, np.radians(theta)[None, :], np.radians(phi)[:, None])
    peak = float(g.max())
    g = g - peak
    cut = g[0]
    below = np.nonzero(cut <= cut[0] - 3.0)[0]
    hpbw = float(2 * theta[below[0]]) if below.size else None
    meta = {
        "source": "measured", "freq_hz": 5.745e9, "lens_name": "wifi-5g-15cm", "peak_db": 0.0,
        "peak_rss_dbm": peak, "hpbw_deg": hpbw,
        "conventions": "theta from look direction; phi from e1 = local up toward e2 = d x e1 (docs/conventions.md)",
        "provenance": {
            "input": str(path), "fit": "a(t) + b(t) sin t cos p + c(t) sin^2 t cos 2p, cubic B-splines",
            "harmonics": harmonics, "calibration": calibration, "knot_step_deg": knot_step_deg, "smooth": smooth,
            "samples": int(fit.residual_db.size), "residual_rms_db": round(fit.rms_db, 3),
            "residual_rms_main_lobe_db": round(fit.rms_main_lobe_db, 3),
            "chain_offsets_db": dict(zip(sweep.tags, np.round(fit.offsets_db, 2).tolist(), strict=True)),
        },
    }
    return Template(theta, phi, g, meta)


def naive_torus_map(path: str | Path, layout_path: str | Path | None = None) -> np.ndarray:
    """The authors' interpolated beam map (their fig04): (360 az, 181 el) on integer degrees, el -90..90.

    Reproduces their construction for the authors-compatible mode: calibrate each antenna by its
    (az + 180, -el) reading, key samples by the naive integer difference (ant_az - inc_az, ant_el - inc_el)
    folded over the poles, skip readings <= -92, average per key, tile in azimuth, cubic griddata.
    """
    from scipy.interpolate import griddata

    sweep = load_chamber(path, layout_path)

    def norm(az, el):
        az = az % 360
        if el > 90:
            el, az = 180 - el, (az + 180) % 360
        elif el < -90:
            el, az = -180 - el, (az + 180) % 360
        return az, el

    ants = [norm(int(a), int(e)) for a, e in zip(sweep.look_az_deg, sweep.look_el_deg, strict=True)]
    incs = [norm(int(a), int(e)) for a, e in zip(sweep.inc_az_deg, sweep.inc_el_deg, strict=True)]
    calib = {}
    for r, inc in enumerate(incs):  # their rule: the last row at an antenna's calibration direction wins
        for j, ant in enumerate(ants):
            if inc == norm(ant[0] + 180, -ant[1]):
                calib[j] = sweep.raw_dbm[r, j]
                break
    samples: dict[tuple[int, int], list[float]] = {}
    for r, inc in enumerate(incs):
        for j, ant in enumerate(ants):
            if sweep.raw_dbm[r, j] <= sweep.floor_dbm:
                continue
            key = norm(int(ant[0] - inc[0]), int(ant[1] - inc[1]))
            samples.setdefault(key, []).append(sweep.raw_dbm[r, j] - calib[j])
    pts = np.array(list(samples.keys()), float)
    vals = np.array([np.mean(v) for v in samples.values()])
    pts = np.vstack([pts, pts + [360, 0], pts - [360, 0]])
    vals = np.tile(vals, 3)
    ga, ge = np.meshgrid(np.arange(0, 361), np.arange(-90, 91))
    gi = griddata(pts, vals, np.stack([ga.ravel(), ge.ravel()], axis=1), method="cubic")
    out = np.zeros((360, 181))
    for (a, e), v in zip(np.stack([ga.ravel(), ge.ravel()], axis=1), gi, strict=True):
        out[int(a) % 360, int(e) + 90] = v
    return out
