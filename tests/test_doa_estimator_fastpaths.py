"""Estimator fast paths against their plain definitions: first-index max, the Horner z-lookup, the fused
grid matmul, and the single path against the batched one."""

import jax.numpy as jnp
import numpy as np

from wi2sar.doa.estimator import (
    _correlation_rows,
    _gains_cols,
    build_table,
    correlation_score,
    estimate,
    first_argmax,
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
