"""Likelihood variant: closed forms on synthetic packets, the fitted noise model on real flight residuals."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from wi2sar.doa import likelihood as L
from wi2sar.doa.flightlog import read_flightlog
from wi2sar.doa.noise import fit_noise, load_noise, sample_rss
from wi2sar.frames import dir_from_azel

PROFILE = L.GainProfile(np.array([0.0, 15.0, 30.0, 45.0, 180.0]), np.array([0.0, -4.0, -10.0, -14.0, -15.0]))
LOOK = dir_from_azel(np.radians([0, 60, 120, 180, 240, 300, 0]), np.radians([30, 30, 30, 30, 30, 30, 90]))


def _packet(u, offset=-60.0):
    return offset + np.asarray(L.gains_db(PROFILE, LOOK, u[None]))[0]


def test_noise_free_packet_peaks_at_truth_and_is_offset_free():
    az, el, u = L.hemisphere_grid(3.0)
    k = 400
    r = _packet(u[k])
    sig = np.full(7, 2.0)
    g = L.gains_db(PROFILE, LOOK, jnp.asarray(u))
    ll = np.asarray(L.loglik(jnp.asarray(r), jnp.zeros(7, bool), jnp.asarray(-127.0), jnp.asarray(sig), g, np.inf))
    assert int(np.argmax(ll)) == k and abs(ll[k]) < 1e-9  # Gaussian: zero residual at the truth
    ll2 = np.asarray(L.loglik(jnp.asarray(r + 7.5), jnp.zeros(7, bool), jnp.asarray(-127.0), jnp.asarray(sig), g,
                              np.inf))
    np.testing.assert_allclose(ll2, ll, atol=1e-9)  # the common offset is profiled out


def test_censored_antenna_adds_the_tobit_term_missing_adds_nothing():
    u = dir_from_azel(np.radians(20.0), np.radians(40.0))
    r = _packet(u)
    sig = np.linspace(1.5, 4.0, 7)
    g = L.gains_db(PROFILE, LOOK, jnp.asarray(u[None]))
    cens = np.zeros(7, bool)
    cens[3] = True
    floor = -80.0
    r_c = r.copy()
    r_c[3] = floor
    ll = float(L.loglik(jnp.asarray(r_c), jnp.asarray(cens), jnp.asarray(floor), jnp.asarray(sig), g, np.inf)[0])
    obs = ~cens
    w = 1 / sig[obs] ** 2
    gg = np.asarray(g)[0]
    c = np.sum(w * (r[obs] - gg[obs])) / w.sum()
    expect = -0.5 * np.sum(w * (r[obs] - gg[obs] - c) ** 2) + norm.logcdf((floor - c - gg[3]) / sig[3])
    assert ll == pytest.approx(expect, abs=1e-9)
    r_m = r.copy()
    r_m[3] = np.nan
    ll_m = float(L.loglik(jnp.asarray(r_m), jnp.zeros(7, bool), jnp.asarray(floor), jnp.asarray(sig), g, np.inf)[0])
    assert ll_m == pytest.approx(-0.5 * np.sum(w * (r[obs] - gg[obs] - c) ** 2), abs=1e-9)


def test_float32_matches_float64():
    _, _, u = L.hemisphere_grid(5.0)
    r = _packet(u[100]) + np.random.default_rng(0).normal(0, 2, 7)
    args = (np.zeros(7, bool), np.float64(-127.0), np.full(7, 2.5))
    g64 = L.gains_db(PROFILE, LOOK, jnp.asarray(u))
    ll64 = L.loglik(jnp.asarray(r), *map(jnp.asarray, args), g64, 4.0)
    g32 = L.gains_db(PROFILE, jnp.asarray(LOOK, jnp.float32), jnp.asarray(u, jnp.float32))
    ll32 = L.loglik(jnp.asarray(r, jnp.float32), jnp.asarray(args[0]), jnp.asarray(args[1], jnp.float32),
                    jnp.asarray(args[2], jnp.float32), g32, 4.0)
    assert ll32.dtype == jnp.float32
    assert int(jnp.argmax(ll32)) == int(jnp.argmax(ll64))


def test_noise_fitted_on_flight_residuals(ae, tmp_path):
    log = read_flightlog(ae / "data/fig11_direction_finding/fig11_dev_subset.csv")
    m = fit_noise(log)
    for name in ("", "paper-2024", "paper-2025-07-09"):
        g = m.profiles[name].gain_db
        assert g[0] == 0.0 and g[2] < -8.0 and np.all(np.diff(g[:4]) < 0)  # a focused main lobe, 15-deg knots
    sig = np.array(list(m.sigma_db.values()))
    assert sig.size == 16 and np.all((sig > 1.0) & (sig < 6.0))
    assert 10 <= np.argmax(m.prior_logp) * 10 - 5 <= 45  # most phones seen 10-45 deg below the horizon
    m.save(tmp_path / "n.json")
    m2 = load_noise(tmp_path / "n.json")
    assert m2.sigma_db == m.sigma_db and np.allclose(m2.prior_logp, m.prior_logp)
    default = load_noise()  # the shipped default, fitted on the same subset
    assert default.meta["rows"] == m.meta["rows"]


def test_sample_rss_reproduces_the_fitted_spread():
    import jax

    m = load_noise()
    lay_dirs = LOOK
    u = np.repeat(dir_from_azel(np.radians([10.0]), np.radians([35.0])), 4000, axis=0)
    r = sample_rss(m, lay_dirs, u, jax.random.PRNGKey(0))
    resid = r - np.median(r, axis=0)
    mad = 1.4826 * np.median(np.abs(resid))
    assert 0.8 * m.sigma_default_db < mad < 1.6 * m.sigma_default_db
