"""Estimator: recovers synthetic directions sub-grid, masks missing/censored antennas, batches, public API."""

import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.array.layout import Layout
from wi2sar.doa import DirectionFinder
from wi2sar.doa.estimator import build_table, correlation_score, estimate, valid_mask
from wi2sar.doa.grid import azel_grid, fibonacci_hemisphere
from wi2sar.frames import dir_from_azel, great_circle_rad
from wi2sar.template.format import Template, save_template
from wi2sar.template.lookup import gains_db, template_arrays

PAPER_AZ = np.array([210.0, 0, 240, 300, 120, 180, 330, 90, 0, 60])
PAPER_EL = np.array([60.0, 90, 30, 30, 30, 30, 60, 60, 30, 30])
B = 24  # one batch size throughout: one compilation per table shape


def _tpl():
    th = np.arange(0, 181.0)
    t = np.radians(th)
    return Template(th, np.array([0.0]), (-14.0 * (1 - np.cos(t)) - 4.0 * np.sin(t) ** 2)[None])


def _layout():
    return Layout(tuple(f"A{i}_1" for i in range(10)), PAPER_AZ, PAPER_EL)


def _truth(n, seed=0):
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 2 * np.pi, n)
    el = np.arcsin(rng.uniform(0.05, 0.98, n))
    return dir_from_azel(az, el)


def _rss(tpl_arrays, look, u, offset=-60.0):
    return np.asarray(gains_db(tpl_arrays, jnp.asarray(look), jnp.asarray(u))) + offset


@pytest.fixture(scope="module")
def setup():
    ta = template_arrays(_tpl())
    look = _layout().look_dirs()
    table = build_table(ta, look, fibonacci_hemisphere(3.0), 3.0, dtype=jnp.float64)
    return ta, look, table


def test_grids_cover_lower_hemisphere():
    f = fibonacci_hemisphere(3.0)
    a = azel_grid(1.0)
    for g in (f, a):
        np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0)
        assert g[:, 2].min() >= 0.0
    assert a.shape[0] == 360 * 90 + 1
    # equal-area: a random lower-hemisphere direction is never far from a grid point
    u = _truth(500, 3)
    assert np.degrees(np.arccos(np.max(u @ f.T, axis=1))).max() < 3.0


def test_noiseless_directions_recovered_sub_grid(setup):
    ta, look, table = setup
    u = _truth(B)
    e = estimate(table, jnp.asarray(_rss(ta, look, u)), jnp.ones((B, 10), bool))
    err = np.degrees(np.asarray(great_circle_rad(np.asarray(e.u), u)))
    assert np.median(err) < 0.3 and err.max() < 1.0  # grid spacing is 3 deg
    assert np.all(np.asarray(e.peak) > 0.999)
    assert np.all(np.asarray(e.n_valid) == 10)


def test_correlation_ignores_common_offset_and_matches_numpy(setup):
    ta, look, table = setup
    u = _truth(B, 1)
    y = _rss(ta, look, u)
    a = np.asarray(estimate(table, jnp.asarray(y), jnp.ones((B, 10), bool)).u)
    b = np.asarray(estimate(table, jnp.asarray(y + 17.0), jnp.ones((B, 10), bool)).u)
    np.testing.assert_allclose(a, b, atol=1e-9)
    mask = np.ones(10, bool)
    mask[[1, 4]] = False
    s = np.asarray(correlation_score(table.gains, jnp.asarray(y[0]), jnp.asarray(mask)))
    g = np.asarray(table.gains)[:, mask]
    yy = y[0, mask] - y[0, mask].mean()
    gg = g - g.mean(axis=1, keepdims=True)
    ref = gg @ yy / (np.linalg.norm(gg, axis=1) * np.linalg.norm(yy))
    np.testing.assert_allclose(s, ref, atol=1e-9)


def test_missing_and_censored_are_masked_not_replaced(setup):
    ta, look, table = setup
    u = _truth(B, 2)
    y = _rss(ta, look, u)
    drop = [0, 5, 7]
    y_missing = y.copy()
    y_missing[:, 0], y_missing[:, 5], y_missing[:, 7] = np.nan, -127.0, -128.0
    e = estimate(table, jnp.asarray(y_missing), valid_mask(jnp.asarray(y_missing)))
    keep = [i for i in range(10) if i not in drop]
    sub = build_table(ta, look[keep], fibonacci_hemisphere(3.0), 3.0, dtype=jnp.float64)
    e2 = estimate(sub, jnp.asarray(y[:, keep]), jnp.ones((B, 7), bool))
    np.testing.assert_allclose(np.asarray(e.u), np.asarray(e2.u), atol=1e-9)
    assert np.all(np.asarray(e.n_valid) == 7)
    # a floor: readings at -92 are censored, the rest still give the right answer on their own
    y_floor = np.maximum(y, -92.0)
    m = np.asarray(valid_mask(jnp.asarray(y_floor), -92.0))
    np.testing.assert_array_equal(m, y > -92.0)


def test_batched_shapes_and_consistency(setup):
    ta, look, table = setup
    u = _truth(B, 4)
    y = _rss(ta, look, u).reshape(4, 6, 10)
    e = estimate(table, jnp.asarray(y), jnp.ones((4, 6, 10), bool))
    assert e.az_rad.shape == (4, 6) and e.u.shape == (4, 6, 3)
    one = estimate(table, jnp.asarray(y[1, 2]), jnp.ones(10, bool))
    assert one.az_rad.shape == ()
    np.testing.assert_allclose(np.asarray(e.u[1, 2]), np.asarray(one.u), atol=1e-9)


def test_pluggable_score_is_used(setup):
    ta, look, table = setup
    u = _truth(4, 5)
    y = jnp.asarray(_rss(ta, look, u))

    def neg_sse(gains, y1, mask):  # least squares with a fitted offset: same optimum as the correlation
        m = mask.astype(gains.dtype)
        r = gains - y1
        off = (r @ m) / jnp.sum(m)
        return -(((r - off[:, None]) ** 2) @ m)

    e = estimate(table, y, jnp.ones((4, 10), bool), score=neg_sse)
    err = np.degrees(np.asarray(great_circle_rad(np.asarray(e.u), u)))
    assert err.max() < 1.0


def test_few_antennas_fall_back_and_none_is_nan(setup):
    _, look, table = setup
    y = np.full((2, 10), -127.0)
    y[0, 3] = -70.0
    e = estimate(table, jnp.asarray(y), valid_mask(jnp.asarray(y)))
    np.testing.assert_allclose(np.asarray(e.u[0]), look[3], atol=1e-6)  # the one antenna heard
    assert np.isnan(float(e.peak[0]))
    assert np.all(np.isnan(np.asarray(e.u[1])))


def test_direction_finder_from_files(tmp_path, ae):
    tpl_path = save_template(tmp_path / "t.npz", _tpl())
    lay = ae / "data" / "fig11_direction_finding" / "fig11_antenna_layout.csv"
    df = DirectionFinder.from_files(tpl_path, lay)
    ta = template_arrays(_tpl())
    u = dir_from_azel(np.radians([40.0, 250.0]), np.radians([25.0, 70.0]))
    y = _rss(ta, df.layout.look_dirs(), u)
    y[1, 2] = np.nan
    az, el, q = df.estimate(y)
    assert az.shape == (2,) and q.shape == (2,)
    assert np.allclose(az, [40.0, 250.0], atol=1.0) and np.allclose(el, [25.0, 70.0], atol=1.0)
    assert np.all(q > 0.99)
    with pytest.raises(ValueError):
        df.estimate(np.zeros(7))


def test_mount_rotation_maps_lens_to_body(setup):
    ta, look, _ = setup
    yaw = np.radians(30.0)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])  # lens->body
    table = build_table(ta, look, fibonacci_hemisphere(3.0), 3.0, lens_to_body=rot, dtype=jnp.float64)
    u_lens = _truth(B, 6)
    e = estimate(table, jnp.asarray(_rss(ta, look, u_lens)), jnp.ones((B, 10), bool))
    err = np.degrees(np.asarray(great_circle_rad(np.asarray(e.u), u_lens @ rot.T)))
    assert err.max() < 1.0


def test_cone_restricts_search_to_the_power_centroid(setup):
    ta, look, table = setup
    u = _truth(B, 7)
    y = jnp.asarray(_rss(ta, look, u))
    m = jnp.ones((B, 10), bool)
    free = estimate(table, y, m)
    cone = estimate(table, y, m, cone_deg=45.0)  # monotone beam: centroid within ~41 deg, so lossless
    np.testing.assert_allclose(np.asarray(cone.u), np.asarray(free.u), atol=1e-6)
    # a tight cone keeps the answer within the cone around the centroid
    tight = estimate(table, y, m, cone_deg=10.0)
    from wi2sar.doa.estimator import power_centroid

    c = np.stack([np.asarray(power_centroid(table, y[i], m[i])) for i in range(B)])
    ang = np.degrees(np.asarray(great_circle_rad(np.asarray(tight.u), c)))
    assert ang.max() < 10.0 + 3.0  # grid point inside the cone, refinement moves < 3 deg
