"""Template lookup against closed forms: analytic templates sampled on grids, frames, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.frames import dir_from_azel
from wi2sar.template.format import Template
from wi2sar.template.lookup import antenna_frames, gains_db, local_angles, template_arrays


def _axi(theta):
    return -14.0 * (1.0 - np.cos(theta)) + 2.0 * np.cos(3 * theta)


def _gen(theta, phi):
    # smooth on the sphere: the phi terms vanish at both poles like sin(theta)^m
    return _axi(theta) + 3.0 * np.sin(theta) * np.cos(phi) + 2.0 * np.sin(theta) ** 2 * np.sin(2 * phi)


def _random_dirs(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _ref_angles(d, u):
    """Independent theta/phi: e1 = normalised projection of up (-z) on the plane normal to d."""
    up = np.array([0.0, 0.0, -1.0])
    e1 = up - (up @ d) * d
    e1 = np.array([1.0, 0.0, 0.0]) if np.linalg.norm(e1) < 1e-9 else e1 / np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    theta = np.arccos(np.clip(u @ d, -1, 1))
    phi = np.arctan2(u @ e2, u @ e1)
    return theta, phi


def test_frames_orthonormal_right_handed_and_convention():
    d = np.vstack([_random_dirs(20), [[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0]]])
    f = np.asarray(antenna_frames(jnp.asarray(d)))
    for k in range(len(d)):
        np.testing.assert_allclose(f[k] @ f[k].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(f[k]) == pytest.approx(1.0)
        np.testing.assert_allclose(f[k, 2], d[k], atol=1e-12)
    assert np.all(f[:20, 0, 2] < 0)  # e1 points up (negative z in FRD)
    np.testing.assert_allclose(f[20, 0], [1, 0, 0])  # vertical: e1 = +x
    np.testing.assert_allclose(f[20, 1], [0, 1, 0])  # d = down: e2 = d x e1 = +y (right)
    np.testing.assert_allclose(f[22, 0], [0, 0, -1])  # nose: e1 = up


def test_local_angles_match_independent_formula():
    d = _random_dirs(7, 1)
    u = _random_dirs(50, 2)
    theta, phi = (np.asarray(a) for a in local_angles(antenna_frames(jnp.asarray(d)), jnp.asarray(u)))
    for i in range(7):
        for k in range(50):
            t, p = _ref_angles(d[i], u[k])
            assert theta[k, i] == pytest.approx(t, abs=1e-9)
            assert np.cos(phi[k, i] - p) == pytest.approx(1.0, abs=1e-9)


def test_axisymmetric_lookup_matches_closed_form():
    th = np.arange(0, 181, 2.0)
    tpl = template_arrays(Template(th, np.array([0.0]), _axi(np.radians(th))[None, :]))
    d = _random_dirs(10, 3)
    u = _random_dirs(400, 4)
    g = np.asarray(gains_db(tpl, jnp.asarray(d), jnp.asarray(u)))
    want = _axi(np.arccos(np.clip(u @ d.T, -1, 1)))
    assert g.shape == (400, 10)
    assert np.max(np.abs(g - want)) < 0.02  # 2-deg samples, cubic: well under 0.1 dB


def test_general_template_lookup_matches_closed_form_including_poles():
    th = np.arange(0, 181, 1.0)
    ph = np.arange(0, 360, 5.0)
    T, P = np.meshgrid(np.radians(th), np.radians(ph))
    tpl = template_arrays(Template(th, ph, _gen(T, P)))
    d = np.vstack([_random_dirs(6, 5), [[0, 0, 1.0]]])
    u = np.vstack([_random_dirs(300, 6), d, -d])  # include u = d (theta 0) and u = -d (theta 180)
    g = np.asarray(gains_db(tpl, jnp.asarray(d), jnp.asarray(u)))
    want = np.array([[_gen(*_ref_angles(d[i], u[k])) for i in range(len(d))] for k in range(len(u))])
    assert np.max(np.abs(g - want)) < 0.02


def test_nonuniform_theta_grid_resamples():
    th = np.concatenate([np.arange(0, 60, 1.0), np.arange(60, 181, 5.0)])
    tpl = template_arrays(Template(th, np.array([0.0]), _axi(np.radians(th))[None, :]))
    t = np.linspace(0, np.pi, 97)
    u = np.stack([np.sin(t), np.zeros_like(t), np.cos(t)], axis=1)
    g = np.asarray(gains_db(tpl, jnp.array([[0.0, 0.0, 1.0]]), jnp.asarray(u)))[:, 0]
    assert np.max(np.abs(g - _axi(t))) < 0.05


def test_gradient_matches_finite_differences():
    th = np.arange(0, 181, 1.0)
    ph = np.arange(0, 360, 10.0)
    T, P = np.meshgrid(np.radians(th), np.radians(ph))
    tpl = template_arrays(Template(th, ph, _gen(T, P)))
    d = jnp.asarray(_random_dirs(5, 7))

    def f(azel, look):
        u = dir_from_azel(azel[0], azel[1])
        return jnp.sum(jnp.sin(gains_db(tpl, look, u) / 7.0))

    x = jnp.array([0.7, 0.4])
    gx, gd = jax.grad(f, argnums=(0, 1))(x, d)
    h = 1e-6
    for k in range(2):
        e = jnp.zeros(2).at[k].set(h)
        assert float(gx[k]) == pytest.approx(float((f(x + e, d) - f(x - e, d)) / (2 * h)), rel=1e-5, abs=1e-7)
    e = jnp.zeros_like(d).at[2, 1].set(h)
    assert float(gd[2, 1]) == pytest.approx(float((f(x, d + e) - f(x, d - e)) / (2 * h)), rel=1e-5, abs=1e-7)
    # gradient is finite exactly at the pole theta = 0
    g0 = jax.grad(lambda u: jnp.sum(gains_db(tpl, d[:1], u)))(d[0])
    assert np.all(np.isfinite(np.asarray(g0)))


def test_float32_path():
    th = np.arange(0, 181, 2.0)
    tpl = template_arrays(Template(th, np.array([0.0]), _axi(np.radians(th))[None, :]), dtype=jnp.float32)
    u = jnp.asarray(_random_dirs(20, 8), jnp.float32)
    g = gains_db(tpl, jnp.array([[0.0, 0.0, 1.0]], jnp.float32), u)
    assert g.dtype == jnp.float32
    want = _axi(np.arccos(np.clip(np.asarray(u)[:, 2], -1, 1)))
    assert np.max(np.abs(np.asarray(g)[:, 0] - want)) < 0.05
