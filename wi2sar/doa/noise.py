"""Noise model fitted on real flight residuals: gain profile, per-antenna noise scale, elevation prior.

``fit_noise(log, rows)`` regresses each packet's observed RSS on the truth direction (rotated into the body frame
with the logged quaternion): ``r_i = c_packet + g(theta_i) + e_i``, g piecewise linear in the off-axis angle
theta_i (unless a template's profile is given), c_packet per packet; then the per-antenna scale of e (robust,
MAD) and a smoothed histogram of the truth depression. The layout engineer's Monte Carlo draws from it via
:func:`sample_rss`. A default fitted on all collections of the shared subset is ``noise_default.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wi2sar.doa.likelihood import GainProfile
from wi2sar.errors import UserError
from wi2sar.frames import rotation_from_quaternion, world_dir_from_bearing

DEFAULT_PATH = Path(__file__).with_name("noise_default.json")
FORMAT = "wi2sar-noise/1"
KNOTS_DEG = np.arange(0.0, 181.0, 15.0)
PRIOR_BINS_DEG = np.arange(-5.0, 96.0, 10.0)


@dataclass(frozen=True)
class NoiseModel:
    """profiles: layout name -> gain against off-axis angle ("" = pooled over layouts, the fallback);
    bias_db: tag -> gain offset of that antenna (dB, cable/NIC); sigma_db: tag -> noise scale (dB);
    sigma_default_db for other tags; nu: Student-t degrees of freedom (inf = Gaussian);
    prior_bins_deg / prior_logp: elevation (depression) prior, log density at bin centres."""

    profiles: dict
    bias_db: dict
    sigma_db: dict
    sigma_default_db: float
    nu: float
    prior_bins_deg: np.ndarray
    prior_logp: np.ndarray
    meta: dict = field(default_factory=dict)

    def profile_for(self, layout_name: str = "") -> GainProfile:
        return self.profiles.get(layout_name, self.profiles[""])

    def antenna_profiles(self, layout) -> GainProfile:
        """Per-antenna profiles of a Layout: gain_db (N, T) (per look-elevation ring where fitted)."""
        ps = [_lookup(self.profiles, layout.name, float(e)) for e in layout.el_deg]
        return GainProfile(ps[0].theta_deg, np.stack([p.gain_db for p in ps]))

    def sigma_for(self, tags) -> np.ndarray:
        """(N,) noise scale of the antennas ``tags``."""
        return np.array([self.sigma_db.get(t, self.sigma_default_db) for t in tags])

    def bias_for(self, tags) -> np.ndarray:
        """(N,) gain offsets (dB) of the antennas ``tags`` (0 for unknown tags)."""
        return np.array([self.bias_db.get(t, 0.0) for t in tags])

    def to_json(self) -> dict:
        return {"format": FORMAT,
                "profiles": {k: {"theta_deg": list(map(float, p.theta_deg)), "gain_db": list(map(float, p.gain_db))}
                             for k, p in self.profiles.items()},
                "bias_db": {k: float(v) for k, v in self.bias_db.items()},
                "sigma_db": {k: float(v) for k, v in self.sigma_db.items()},
                "sigma_default_db": float(self.sigma_default_db),
                "nu": float(self.nu) if np.isfinite(self.nu) else "inf",
                "prior": {"bins_deg": list(map(float, self.prior_bins_deg)), "logp": list(map(float, self.prior_logp))},
                "meta": self.meta}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")


def load_noise(path: str | Path = DEFAULT_PATH) -> NoiseModel:
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        if d.get("format") != FORMAT:
            raise UserError(f"{path}: format is {d.get('format')!r}, expected {FORMAT!r}")
        profiles = {k: GainProfile(np.array(p["theta_deg"]), np.array(p["gain_db"])) for k, p in d["profiles"].items()}
        return NoiseModel(profiles, dict(d["bias_db"]), dict(d["sigma_db"]), float(d["sigma_default_db"]),
                          float(d["nu"]),
                          np.array(d["prior"]["bins_deg"]), np.array(d["prior"]["logp"]), d.get("meta", {}))
    except FileNotFoundError:
        raise UserError(f"{path}: noise model not found") from None
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        if isinstance(exc, UserError):
            raise
        raise UserError(f"{path}: not a {FORMAT} file ({exc})") from None


def _lookup(profiles: dict, layout_name: str, ring_el_deg: float) -> GainProfile:
    return profiles.get(f"{layout_name}@{ring_el_deg:g}", profiles.get(layout_name, profiles[""]))


def truth_body_dirs(log) -> np.ndarray:
    """(R, 3) body-frame (FRD) unit vectors toward the phone, from the truth and the logged quaternion."""
    v = world_dir_from_bearing(np.radians(log.truth_az_deg), np.radians(log.truth_el_deg))
    return np.einsum("rji,rj->ri", rotation_from_quaternion(log.quat), v)


def _hat(theta_deg: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear basis (..., K) at theta (...,)."""
    t = np.clip(theta_deg, knots[0], knots[-1])
    return np.maximum(0.0, 1.0 - np.abs(t[..., None] - knots) / np.diff(knots).mean())


def _off_axis(log, rows) -> np.ndarray:
    look = np.stack([lay.look_dirs() for lay in log.layouts])[log.layout_id[rows]]  # (R, N, 3)
    cos = np.einsum("rni,ri->rn", look, truth_body_dirs(log)[rows])
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def fit_noise(log, rows: np.ndarray | None = None, profile: GainProfile | None = None, nu: float = 4.0,
              prior_weight: float = 1.0, min_layout_rows: int = 100, by_ring: bool = False) -> NoiseModel:
    """Fit a NoiseModel on the rows ``rows`` (bool (R,), default: all with truth) of a FlightLog.

    profile None: the gain profile is fitted too (knots every 15 deg off axis, least squares with a per-packet
    offset and a per-antenna gain offset), pooled and per layout with at least min_layout_rows rows
    (by_ring: one profile per look-elevation ring; it generalizes worse across collections).
    prior_weight scales the elevation log-prior (0 = flat).
    """
    ok_rows = np.isfinite(log.truth_az_deg) & np.isfinite(log.truth_el_deg)
    rows = ok_rows if rows is None else (np.asarray(rows, bool) & ok_rows)
    if rows.sum() < 20:
        raise UserError(f"{log.path}: need at least 20 rows with truth to fit a noise model, got {int(rows.sum())}")
    theta = _off_axis(log, rows)
    rss = log.rss_dbm[rows]
    obs = np.isfinite(rss) & ~log.censored[rows]
    n = obs.sum(axis=1, keepdims=True)
    use = (n >= 3)[:, 0]
    obs, rss, theta, n = obs[use], rss[use], theta[use], n[use]
    r = np.where(obs, rss, 0.0)
    r_c = (r - r.sum(1, keepdims=True) / n) * obs
    tags = np.array([log.layouts[k].tags for k in log.layout_id[rows][use]])  # (R, N)
    names = np.array([log.layouts[k].name for k in log.layout_id[rows][use]])
    utags = sorted(set(tags.ravel().tolist()))
    onehot = (tags[..., None] == np.array(utags)).astype(float)  # (R, N, T)

    def centred(x, sel):  # remove each packet's mean over its observed antennas (the offset c)
        o = obs[sel][..., None]
        x = x * o
        return (x - x.sum(1, keepdims=True) / n[sel][..., None]) * o

    look_el = np.stack([lay.el_deg for lay in log.layouts])[log.layout_id[rows][use]]  # (R, N) ring of each
    rings = sorted(set(look_el.ravel().tolist()))

    def fit(sel, basis_knots, by_ring=False):
        h = _hat(theta[sel], basis_knots)
        if by_ring:  # one profile per look-elevation ring: (R, N, G * K)
            ring1 = (look_el[sel][..., None] == np.array(rings)).astype(float)
            h = (ring1[..., :, None] * h[..., None, :]).reshape(*h.shape[:2], -1)
        k = h.shape[-1]
        x = np.concatenate([centred(h, sel), centred(onehot[sel], sel)], axis=-1)
        a = np.linalg.lstsq(x.reshape(-1, x.shape[-1]), r_c[sel].ravel(), rcond=None)[0]
        prof = a[:k].reshape(-1, basis_knots.size)
        return prof - prof.max(axis=1, keepdims=True), a[k:]

    profiles, bias = {}, {}
    if profile is None:
        a, b = fit(np.ones(len(names), bool), KNOTS_DEG)
        profiles[""] = GainProfile(KNOTS_DEG.copy(), a[0])
        bias = dict(zip(utags, (b - b.mean()).tolist(), strict=True))
        for name in sorted(set(names.tolist())):
            sel = names == name
            if sel.sum() >= min_layout_rows:
                profiles[name] = GainProfile(KNOTS_DEG.copy(), fit(sel, KNOTS_DEG)[0][0])
                if by_ring:
                    for ring, prof in zip(rings, fit(sel, KNOTS_DEG, True)[0], strict=True):
                        if np.any(look_el[sel] == ring):
                            profiles[f"{name}@{ring:g}"] = GainProfile(KNOTS_DEG.copy(), prof)
    else:
        profiles[""] = profile
    g = np.stack([[np.interp(theta[i, j], *_lookup(profiles, names[i], look_el[i, j])) for j in range(theta.shape[1])]
                  for i in range(len(names))])
    g = g + np.vectorize(lambda t: bias.get(t, 0.0))(tags)
    g_c = (g - (g * obs).sum(1, keepdims=True) / n) * obs
    resid = np.where(obs, r_c - g_c, np.nan) * np.sqrt(n / np.maximum(n - 1, 1))  # undo the offset's dof
    sigma = {}
    for t in np.unique(tags):
        e = resid[tags == t]
        e = e[np.isfinite(e)]
        if e.size >= 10:
            sigma[str(t)] = float(1.4826 * np.median(np.abs(e - np.median(e))))
    all_e = resid[np.isfinite(resid)]
    sigma_default = float(1.4826 * np.median(np.abs(all_e - np.median(all_e))))
    el = log.truth_el_deg[rows]
    h, _ = np.histogram(el, bins=np.r_[PRIOR_BINS_DEG - 5.0, PRIOR_BINS_DEG[-1] + 5.0])
    dens = (h + 0.5 * h.mean() + 1.0) / (h.sum() + 1.0)  # smoothed: never rules a bin out
    logp = prior_weight * (np.log(dens) - np.log(dens.max()))
    cids = sorted(set(log.collection_id[rows].tolist()))
    meta = {"fitted_on": cids, "rows": int(use.sum()), "residual_sd_db": float(np.std(all_e)),
            "source": log.path}
    return NoiseModel(profiles, bias, sigma, sigma_default, float(nu), PRIOR_BINS_DEG.copy(), logp, meta)


def sample_rss(model: NoiseModel, look_dirs: np.ndarray, u_body: np.ndarray, key, offset_dbm: float = -70.0,
               tags=None, layout_name: str = "") -> np.ndarray:
    """Monte Carlo RSS (..., N) dBm toward body directions u_body (..., 3): profile gain + Student-t noise.

    look_dirs: (N, 3) of the layout; tags: names for per-antenna sigma (default: the model's default sigma).
    key: a jax PRNG key. No floor applied (callers censor at their receiver's floor).
    """
    import jax

    prof = model.profile_for(layout_name)
    g = np.interp(np.degrees(np.arccos(np.clip(u_body @ look_dirs.T, -1, 1))), prof.theta_deg, prof.gain_db)
    sig = model.sigma_for(tags) if tags is not None else np.full(look_dirs.shape[0], model.sigma_default_db)
    e = np.asarray(jax.random.t(key, model.nu, g.shape))  # sigma is the Student-t scale, as in the likelihood
    return offset_dbm + g + e * sig
