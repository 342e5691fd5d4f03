"""Estimator fast paths against their plain definitions: first-index max (and its integer-key form), the Horner
z-lookup, the fused grid matmul, the single path against the batched one, and the fused one-snapshot path (the
flight loop's call) against the general path and the independent NumPy implementation on real flight rows."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.doa.estimator import (
    _correlation_rows,
    _fast_ok,
    _gains_cols,
    _single_fast,
    _single_general,
    build_table,
    correlation_score,
    estimate,
    first_argmax,
    key_argmax,
    valid_mask,
)
from wi2sar.doa.grid import fibonacci_hemisphere
from wi2sar.frames import dir_from_azel
from wi2sar.template.format import Template
from wi2sar.template.lookup import gains_db, template_arrays

AZ = np.radians([210.0, 0, 240, 300, 120, 180, 330, 90, 0, 60])
EL = np.radians([60.0, 90, 30, 30, 30, 30, 60, 60, 30, 30])


def _table():
    th = np.arange(0, 181.0)
    t = np.radians(th)
    tpl = Template(th, np.array([0.0]), (-14.0 * (1 - np.cos(t)) - 4.0 * np.sin(t) ** 2 + 2 * np.cos(3 * t))[None])
    ta = template_arrays(tpl)
    look = dir_from_azel(AZ, EL)
    return ta, look, build_table(ta, look, fibonacci_hemisphere(4.0), 4.0, dtype=jnp.float64)


def test_first_argmax_is_argmax_with_ties():
    rng = np.random.default_rng(0)
    s = np.round(rng.normal(size=(50, 37)), 1)  # many ties
    s[3] = -np.inf
    k, mx = first_argmax(jnp.asarray(s))
    np.testing.assert_array_equal(np.asarray(k), np.argmax(s, axis=1))
    np.testing.assert_array_equal(np.asarray(mx), s.max(axis=1))


def test_horner_lookup_matches_template_interpolation():
    ta, look, table = _table()
    rng = np.random.default_rng(1)
    u = dir_from_azel(rng.uniform(0, 2 * np.pi, 200), rng.uniform(0, np.pi / 2, 200))
    exact = np.asarray(gains_db(ta, jnp.asarray(look), jnp.asarray(u)))  # (200, N)
    fast = np.asarray(_gains_cols(table, jnp.asarray(u))).T
    assert np.abs(fast - exact).max() < 2e-3  # dB


def test_fused_grid_matmul_equals_correlation_score():
    _, _, table = _table()
    rng = np.random.default_rng(2)
    y = rng.normal(-60, 8, size=(6, 10))
    m = rng.uniform(size=(6, 10)) > 0.3
    rows = np.asarray(_correlation_rows(table, jnp.asarray(y), jnp.asarray(m)))
    for b in range(6):
        ref = np.asarray(correlation_score(table.gains, jnp.asarray(y[b]), jnp.asarray(m[b]), table.gains_sq))
        np.testing.assert_allclose(rows[b], ref, atol=1e-9)


def test_single_path_equals_batched_path():
    ta, look, table = _table()
    rng = np.random.default_rng(3)
    u = dir_from_azel(rng.uniform(0, 2 * np.pi, 8), rng.uniform(0.1, 1.4, 8))
    y = np.asarray(gains_db(ta, jnp.asarray(look), jnp.asarray(u))) + rng.normal(0, 2, (8, 10)) - 60
    m = np.ones_like(y, bool)
    m[0, :4] = False
    batch = estimate(table, jnp.asarray(y), jnp.asarray(m))
    for b in range(8):
        one = estimate(table, jnp.asarray(y[b]), jnp.asarray(m[b]))
        np.testing.assert_allclose(np.asarray(one.u), np.asarray(batch.u[b]), atol=1e-9)


def test_key_argmax_is_first_argmax_with_ties_and_infinities():
    rng = np.random.default_rng(4)
    for dtype in (np.float32, np.float64):
        s = np.round(rng.normal(size=(40, 300)), 1).astype(dtype)  # many ties, negative and positive
        s[:, ::7] = -np.inf
        s[3] = -np.inf
        s[5, 17] = np.inf
        for row in s:
            k, mx = key_argmax(jnp.asarray(row))
            assert int(k) == int(np.argmax(row)) and float(mx) == float(row.max())


@pytest.mark.parametrize("cone", [None, 45.0])
def test_fused_single_path_equals_general_single_path(cone):
    ta, look, table = _table()
    assert _fast_ok(table, correlation_score)
    rng = np.random.default_rng(5)
    u = dir_from_azel(rng.uniform(0, 2 * np.pi, 12), rng.uniform(0.05, 1.5, 12))
    y = np.asarray(gains_db(ta, jnp.asarray(look), jnp.asarray(u))) + rng.normal(0, 2, (12, 10)) - 60
    m = rng.uniform(size=(12, 10)) > 0.2
    m[0], m[1, 2:], m[2, 3:] = False, False, False  # none, 2 and 3 antennas heard
    fast = jax.jit(partial(_single_fast, levels=3, lobe_deg=30.0, cone_deg=cone))
    general = jax.jit(partial(_single_general, score=correlation_score, levels=3, lobe_deg=30.0, cone_deg=cone))
    for b in range(12):
        a, g = fast(table, jnp.asarray(y[b]), jnp.asarray(m[b])), general(table, jnp.asarray(y[b]), jnp.asarray(m[b]))
        for f in ("u", "az_rad", "el_rad", "peak", "margin", "n_valid"):
            np.testing.assert_allclose(np.asarray(getattr(a, f)), np.asarray(getattr(g, f)), atol=1e-9, err_msg=f)


@pytest.fixture(scope="module")
def flight_rows(ae):
    from wi2sar.doa.flightlog import read_flightlog

    log = read_flightlog(ae / "data" / "fig11_direction_finding" / "fig11_dev_subset.csv")
    rss = np.where(np.isfinite(log.rss_dbm), log.rss_dbm, -127.0)
    return log, rss, np.arange(0, len(rss), 11)  # ~150 rows, both layouts, every floor, some with < 3 antennas


@pytest.mark.parametrize("cone", [45.0, None])
def test_flight_call_matches_numpy_reference_on_real_flight_rows(ae, flight_rows, cone):
    """The flight loop's one-snapshot call (the fused path), float64 table, against the plain-NumPy search."""
    from wi2sar.doa import DirectionFinder
    from wi2sar.doa.numpy_ref import NumpyEstimator
    from wi2sar.frames import great_circle_rad
    from wi2sar.template.chamber import template_from_chamber

    log, rss, rows = flight_rows
    tpl = template_from_chamber(ae / "algorithm" / "data" / "case5-3d" / "sheet.tsv")
    n_few = 0
    for k, lay in enumerate(log.layouts):
        df = DirectionFinder(tpl, lay, dtype=jnp.float64, cone_deg=cone)
        assert _fast_ok(df.table, df.score)
        ref = NumpyEstimator(df.table, df.levels, np.float64, cone_deg=cone)
        for i in rows[log.layout_id[rows] == k]:
            floor = None if log.floor_dbm[i] <= -127 else float(log.floor_dbm[i])
            mask = np.asarray(valid_mask(jnp.asarray(rss[i]), floor))
            u_ref, peak_ref = ref.estimate(rss[i], mask)
            az, el, q = df.estimate(rss[i], floor_dbm=floor)  # numpy in/out, as onboard
            full = df.estimate_full(rss[i], floor_dbm=floor)
            n_few += int(mask.sum() < 3)
            if mask.sum() == 0:
                assert np.isnan(az) and np.isnan(q)
                continue
            assert np.degrees(float(great_circle_rad(np.asarray(full.u), u_ref))) < 1e-6
            u = dir_from_azel(np.radians(az), np.radians(el))
            assert np.degrees(float(great_circle_rad(u, u_ref))) < 1e-4  # az, el in degrees via float32 output
            if np.isfinite(peak_ref):
                assert abs(q - peak_ref) < 1e-6 and abs(float(full.peak) - peak_ref) < 1e-9
            else:
                assert np.isnan(q)
    assert n_few > 0  # the few-antenna fallback was exercised too
