"""Fisher bound and ambiguity term of wi2sar.array: closed forms and finite differences."""

import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.array.ambiguity import ambiguity, far_mask, signatures
from wi2sar.array.beam import gaussian_gain_fn, template_gain_fn
from wi2sar.array.bound import (
    bound_map,
    fisher_offset_eliminated,
    hemisphere_grid,
    rms_bound,
    tangent_basis,
    tangent_gradients,
)
from wi2sar.frames import dir_from_azel
from wi2sar.template.format import Template


def ring(n, theta0_deg, az0_deg=0.0):
    az = np.radians(az0_deg + 360.0 * np.arange(n) / n)
    return jnp.asarray(dir_from_azel(az, np.full(n, np.radians(90.0 - theta0_deg))))


@pytest.mark.parametrize("n,theta0,hpbw,sigma", [(6, 30.0, 60.0, 2.0), (5, 40.0, 80.0, 3.0)])
def test_ring_bound_matches_closed_form(n, theta0, hpbw, sigma):
    # g = -12 (theta/H)^2: at nadir every ring antenna has |grad| a = 24 theta0 / H^2 pointing at it; the
    # gradients sum to zero and sum r r^T = N/2 I, so J = N a^2 / (2 sigma^2) I, bound = 2 sigma / (a sqrt N).
    gain = gaussian_gain_fn(hpbw, floor_db=-500.0)
    a = 24.0 * np.radians(theta0) / np.radians(hpbw) ** 2
    b = bound_map(gain, ring(n, theta0), jnp.array([[0.0, 0.0, 1.0]]), sigma, prior_rad=None)
    np.testing.assert_allclose(float(b.bound_rad[0]), 2 * sigma / (a * np.sqrt(n)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(b.fisher[0]), n * a**2 / (2 * sigma**2) * np.eye(2), rtol=1e-6,
                               atol=1e-9)


def _template():
    theta = np.arange(0.0, 181.0, 2.0)
    phi = np.arange(0.0, 360.0, 30.0)
    g = -12 * (theta[None] / 65.0) ** 2 * (1 + 0.2 * np.cos(np.radians(phi))[:, None])
    return Template(theta, phi, np.maximum(g, -25.0), {"source": "model"})


def test_tangent_gradients_match_finite_differences():
    gain = template_gain_fn(_template())
    look = ring(4, 50.0, 10.0)
    u = jnp.asarray(hemisphere_grid(7, el_min_deg=10.0))
    grads = np.asarray(tangent_gradients(gain, look, u))
    t1, t2 = tangent_basis(u)
    h = 1e-5
    for k, t in enumerate((t1, t2)):
        up = u + h * t
        um = u - h * t
        up, um = (x / jnp.linalg.norm(x, axis=-1, keepdims=True) for x in (up, um))
        fd = (np.asarray(gain(look, up)) - np.asarray(gain(look, um))) / (2 * h)
        np.testing.assert_allclose(grads[..., k], fd, rtol=1e-4, atol=1e-4)


def test_offset_elimination_and_weights():
    rng = np.random.default_rng(1)
    grads = jnp.asarray(rng.normal(size=(3, 5, 2)))
    sigma = jnp.asarray([1.0, 2.0, 1.5, 3.0, 0.5])
    j = np.asarray(fisher_offset_eliminated(grads, sigma))
    # independent: profile out c from the full (2 + 1)-parameter Fisher information (Schur complement)
    for m in range(3):
        a = np.concatenate([np.asarray(grads[m]), np.ones((5, 1))], axis=1)
        full = a.T @ np.diag(1 / np.asarray(sigma) ** 2) @ a
        schur = full[:2, :2] - np.outer(full[:2, 2], full[2, :2]) / full[2, 2]
        np.testing.assert_allclose(j[m], schur, rtol=1e-10, atol=1e-12)
    # a common shift of every gradient (a gradient of the offset) carries no information
    np.testing.assert_allclose(np.asarray(fisher_offset_eliminated(grads + jnp.array([3.0, -1.0]), sigma)), j,
                               rtol=1e-10, atol=1e-10)
    # one heard antenna: no information, the bound falls back to the prior (sqrt 2 * prior)
    heard = jnp.asarray([1.0, 0, 0, 0, 0])
    j1 = fisher_offset_eliminated(grads, sigma, heard)
    np.testing.assert_allclose(np.asarray(rms_bound(j1, 0.5)), np.sqrt(2) * 0.5, rtol=1e-9)


def test_two_antennas_are_always_ambiguous():
    # with two antennas the de-meaned signature is +-(g1 - g2)/2: normalised it is +-1, so any far direction
    # on the same side is a perfect alias (A = 1); with a ring of six it is not.
    u = hemisphere_grid(60)
    v = hemisphere_grid(200)
    mask = far_mask(u, v, 30.0)
    gain = gaussian_gain_fn(60.0)
    two = ring(2, 45.0)
    np.testing.assert_allclose(np.asarray(ambiguity(gain, two, jnp.asarray(u), jnp.asarray(v), mask)), 1.0,
                               atol=1e-9)
    six = jnp.concatenate([ring(6, 60.0), jnp.array([[0.0, 0.0, 1.0]])])
    a_hard = np.asarray(ambiguity(gain, six, jnp.asarray(u), jnp.asarray(v), mask))
    a_soft = np.asarray(ambiguity(gain, six, jnp.asarray(u), jnp.asarray(v), mask, tau=0.02))
    assert a_hard.max() < 0.999
    assert np.all(a_soft <= a_hard + 1e-12)
    s = np.asarray(signatures(gain, six, jnp.asarray(u)))
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(s.sum(1), 0.0, atol=1e-9)


def test_posterior_error_limits():
    from wi2sar.array.ambiguity import posterior_error

    gain = gaussian_gain_fn(60.0)
    look = jnp.concatenate([ring(6, 60.0), jnp.array([[0.0, 0.0, 1.0]])])
    v = jnp.asarray(hemisphere_grid(4000))
    nadir = jnp.array([[0.0, 0.0, 1.0]])
    # flat posterior (sigma -> inf) over a uniform hemisphere: mean chord^2 = 2 (1 - u . E[v]) = 2 (1 - 1/2) = 1
    np.testing.assert_allclose(float(posterior_error(gain, look, nadir, v, 1e6)[0]), 1.0, rtol=2e-3)
    # sharp posterior (sigma -> 0) at a truth on the grid: zero
    assert float(posterior_error(gain, look, v[:5], v, 1e-3).max()) < 1e-6


def test_censored_posterior_error_drops_unheard_antennas():
    # heard weights 1/0: the censored posterior equals the one of the array without the unheard antennas
    from wi2sar.array.ambiguity import posterior_error

    gain = gaussian_gain_fn(60.0)
    look = jnp.concatenate([ring(6, 60.0), jnp.array([[0.0, 0.0, 1.0]])])
    u = jnp.asarray(hemisphere_grid(20))
    v = jnp.asarray(hemisphere_grid(300))
    ones = jnp.ones((20, 7))
    np.testing.assert_allclose(posterior_error(gain, look, u, v, 2.0, ones), posterior_error(gain, look, u, v, 2.0),
                               rtol=1e-10)
    keep = np.array([True, False, True, True, False, True, True])
    heard = jnp.broadcast_to(jnp.asarray(keep, float), (20, 7))
    np.testing.assert_allclose(posterior_error(gain, look, u, v, 2.0, heard),
                               posterior_error(gain, look[keep], u, v, 2.0), rtol=1e-9)
