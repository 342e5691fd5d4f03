"""GRIN ray tracer: closed forms (ideal Luneburg focus, Bouguer invariant, ray-tube power), notes' defocus
table, and gradients against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.optics.params import OpticsParams
from wi2sar.optics.rays import defocus_rad, parallel_rays, trace, trajectory

R = 0.075
IDEAL = OpticsParams(radius_m=R, freq_hz=5.745e9)


def test_ideal_lens_focuses_every_parallel_ray_on_the_antipode():
    b = jnp.linspace(0.0, 0.98, 25) * R
    err = np.degrees(np.asarray(jax.jit(defocus_rad)(IDEAL, b)))
    assert np.all(err < 0.1), err.max()
    # an oblique bundle focuses on its own antipode
    u = jnp.array([0.3, -0.4, 0.866])
    u = u / jnp.linalg.norm(u)
    e1 = jnp.cross(u, jnp.array([1.0, 0.0, 0.0]))
    e1 = e1 / jnp.linalg.norm(e1)
    offs = jnp.linspace(-0.95, 0.95, 9)[:, None] * R * e1
    res = jax.jit(trace)(IDEAL, offs - 1.5 * R * u, jnp.broadcast_to(u, offs.shape))
    ang = np.degrees(np.arccos(np.clip(np.asarray(res.exit_pos @ u) / R, -1, 1)))
    assert bool(np.all(res.valid)) and np.all(ang < 0.1), ang


@pytest.mark.parametrize("profile", [dict(floor=1.25), dict(contrast_scale=0.8), dict(contrast_scale=0.5, floor=1.1)])
def test_bouguer_invariant_is_conserved(profile):
    p = IDEAL._replace(**profile)
    traj = jax.jit(trajectory)
    for b in (0.3 * R, 0.7 * R, 0.93 * R):
        ys = traj(p, jnp.array([b, 0.0, -1.5 * R]), jnp.array([0.0, 0.0, 1.0]))
        inside = np.linalg.norm(np.asarray(ys[:, :3]), axis=-1) <= R
        inv = np.linalg.norm(np.cross(np.asarray(ys[:, :3]), np.asarray(ys[:, 3:6])), axis=-1)[inside]
        assert inside.sum() > 50
        np.testing.assert_allclose(inv, b, rtol=1e-7)  # n r sin(psi) = b (n = 1 outside)


def test_defocus_matches_the_notes_table():
    b = jnp.array([0.5, 0.8, 0.9, 0.95]) * R
    table = {(1.0, 1.25): [0.6, 2.7, 6.9, 17.4], (0.8, 1.0): [3.7, 8.4, 12.9, 18.7],
             (0.5, 1.0): [10.9, 24.0, 34.5, 45.0]}
    defocus = jax.jit(defocus_rad)
    for (c, f), ref in table.items():
        got = np.degrees(np.asarray(defocus(IDEAL._replace(contrast_scale=c, floor=f), b)))
        np.testing.assert_allclose(got, ref, atol=0.5)


def test_ray_tube_power_is_conserved_through_the_ideal_lens():
    """Power in the entry annulus 2 pi b db equals power in the exit cone 2 pi sin(a) da at the focus, with
    the closed-form feed-side intensity I(a) = R^2 cos(a) (Luneburg): d sin(a)/db = 1/R along every ray."""
    b = jnp.linspace(0.05, 0.95, 19) * R

    def exit_angle(bb):
        o, d = parallel_rays(R, bb[None])
        res = trace(IDEAL, o, d)
        return jnp.arccos(jnp.clip(res.exit_dir[0, 2], -1.0, 1.0))

    alpha, dalpha_db = jax.jit(jax.vmap(jax.value_and_grad(exit_angle)))(b)
    tube_in = b  # b db / (2 pi), per unit db
    tube_out = R**2 * jnp.cos(alpha) * jnp.sin(alpha) * dalpha_db  # I(a) sin(a) da, per unit db
    np.testing.assert_allclose(np.asarray(tube_out), np.asarray(tube_in), rtol=2e-3)
    np.testing.assert_allclose(np.sin(np.asarray(alpha)), np.asarray(b) / R, atol=1e-4)


def test_gradients_match_finite_differences():
    base = OpticsParams(radius_m=R, freq_hz=5.745e9, contrast_scale=0.85, floor=1.15, skin_m=0.001)
    b = jnp.array([0.45 * R, 0.8 * R])

    def loss(p):
        return jnp.sum(defocus_rad(p, b))

    g = jax.jit(jax.grad(loss))(base)
    loss = jax.jit(loss)
    for name, step in (("contrast_scale", 1e-5), ("floor", 1e-5), ("radius_m", 1e-7), ("skin_m", 1e-7),
                       ("material_eps", 1e-5)):
        v = getattr(base, name)
        fd = (loss(base._replace(**{name: v + step})) - loss(base._replace(**{name: v - step}))) / (2 * step)
        np.testing.assert_allclose(float(getattr(g, name)), float(fd), rtol=2e-3, atol=1e-6, err_msg=name)
