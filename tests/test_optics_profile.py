"""Permittivity profile exponent q (eps = 1 + c (1 - (r/R)^q)): q = 2 is the old formula bit for bit, closed
forms at other q, gradients in q against finite differences, and the lens spec's ``[profile] exponent``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.errors import UserError
from wi2sar.optics import OpticsParams, default_config, eps_complex, eps_real, params_from_spec, pattern_db
from wi2sar.optics.params import as_arrays

R, F = 0.075, 5.745e9
X = jnp.linspace(0.0, 1.0, 101)


def _old_eps_real(p, x):  # eps_real before profile_exponent existed
    return jnp.maximum(p.floor, 1.0 + p.contrast_scale * (1.0 - x**2))


@pytest.mark.parametrize("floor,contrast", [(1.0, 1.0), (1.25, 1.0), (1.0, 0.571)])
def test_q2_is_the_old_formula(floor, contrast):
    p = OpticsParams(R, F, contrast_scale=contrast, floor=floor)
    assert p.profile_exponent is None  # the default: q = 2 through the old graph
    for q in (None, 2.0):  # 2.0 given: the general (r/R)^q form, equal to rounding
        pq = as_arrays(p._replace(profile_exponent=q))
        np.testing.assert_array_equal(np.asarray(eps_real(pq, X)), np.asarray(_old_eps_real(pq, X)))
        np.testing.assert_allclose(np.asarray(jax.jit(eps_real)(pq, X)), np.asarray(jax.jit(_old_eps_real)(pq, X)),
                                   rtol=3e-16, atol=0)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_default_pattern_is_unchanged_bit_for_bit(monkeypatch, dtype):
    import wi2sar.optics.params as params_mod
    from wi2sar.optics import cuts_db

    cfg = default_config(R, F, probe="element", n_core=80, n_len=5)
    p = OpticsParams(R, F, contrast_scale=0.9, floor=1.25, skin_m=5e-4, loss_tangent=0.01)
    theta = jnp.radians(jnp.arange(0.0, 181.0, 5.0)).astype(dtype)

    def cuts(q):  # a fresh lambda: a fresh trace
        return np.asarray(jax.jit(lambda pp, t: cuts_db(pp, t, cfg))(as_arrays(q, dtype), theta))

    new, new2 = cuts(p), cuts(p._replace(profile_exponent=2.0))
    monkeypatch.setattr(params_mod, "eps_real", _old_eps_real)
    old = cuts(p)
    np.testing.assert_array_equal(new, old)
    np.testing.assert_allclose(new2, old, rtol=0, atol=1e-10 if dtype == jnp.float64 else 2e-3)


def test_closed_forms_at_other_q():
    p1 = OpticsParams(R, F, profile_exponent=1.0)  # eps = 2 - r/R: 1.5 at r/R = 0.5
    np.testing.assert_allclose(float(eps_real(p1, jnp.asarray(0.5))), 1.5, rtol=0, atol=1e-15)
    p3 = OpticsParams(R, F, contrast_scale=0.8, profile_exponent=3.0)  # 1 + 0.8 (1 - 0.125) = 1.7
    np.testing.assert_allclose(float(eps_real(p3, jnp.asarray(0.5))), 1.7, rtol=1e-14)
    # every q: eps 1 + c at the centre, 1 at the rim; the complex part follows the PLA fraction
    for q in (1.0, 1.5, 3.7):
        pq = OpticsParams(R, F, contrast_scale=0.9, profile_exponent=q, loss_tangent=0.01)
        e = np.asarray(eps_complex(pq, jnp.asarray([0.0, 1.0])))
        np.testing.assert_allclose(e.real, [1.9, 1.0], rtol=1e-14)
        np.testing.assert_allclose(e.imag, [1.9 * 0.01 * 0.9 / 1.7, 0.0], atol=1e-15)


@pytest.mark.parametrize("q", [1.0, 2.0, 3.0])
def test_grad_in_q_is_finite_and_matches_finite_differences(q):
    def f(qq):
        return jnp.sum(eps_real(as_arrays(OpticsParams(R, F, contrast_scale=0.9, profile_exponent=qq)), X))

    g = float(jax.grad(f)(q))
    h = 1e-6
    fd = float((f(q + h) - f(q - h)) / (2 * h))
    assert np.isfinite(g) and g > 0  # a larger q fills the lens: more permittivity everywhere inside
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    # and in r/R, at the centre included
    for x0 in (0.0, 0.3):
        gr = jax.grad(lambda x: eps_real(as_arrays(OpticsParams(R, F, profile_exponent=q)), x))(x0)
        want = -q * x0 ** (q - 1.0) if x0 > 0 else 0.0  # at the centre: 0 (for q = 1 a kink; 0 is a subgradient)
        np.testing.assert_allclose(float(gr), want, rtol=1e-12)


@pytest.mark.slow
def test_pattern_grad_in_q_matches_finite_differences():
    cfg = default_config(R, F, probe="element", n_core=80, n_len=5)
    theta = jnp.radians(jnp.asarray([0.0, 20.0, 40.0]))

    def f(q):
        return jnp.sum(pattern_db(as_arrays(OpticsParams(R, F, floor=1.25, profile_exponent=q)), theta, cfg))

    g, h = float(jax.grad(f)(2.5)), 1e-4
    fd = float((f(2.5 + h) - f(2.5 - h)) / (2 * h))
    assert np.isfinite(g)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)


def test_spec_profile_exponent(tmp_path, root):
    from wi2sar.spec import load_lens

    base = (root / "lenses" / "wifi-5g-15cm.toml").read_text()
    spec = load_lens(root / "lenses" / "wifi-5g-15cm.toml")
    assert spec.profile.exponent == 2.0 and params_from_spec(spec).profile_exponent is None
    assert "exponent" not in spec.to_dict()["profile"]  # the default leaves the spec hash as it was
    p = tmp_path / "q.toml"
    p.write_text(base.replace("contrast_scale = 1.0", "contrast_scale = 1.0\nexponent = 1.5")
                 .replace('"layouts/paper-2024.json"', f'"{root / "lenses" / "layouts" / "paper-2024.json"}"'))
    sq = load_lens(p)
    assert sq.profile.exponent == 1.5 and params_from_spec(sq).profile_exponent == 1.5
    assert sq.hash() != spec.hash()
    x = np.linspace(0, 1, 11)
    np.testing.assert_allclose(np.asarray(sq.eps_at(x)),
                               np.asarray(eps_real(params_from_spec(sq, profile="truncated")
                                                   ._replace(profile_exponent=1.5), x)))
    assert params_from_spec(sq, profile="ideal").profile_exponent is None
    for bad in ("0.5", "7.0", '"two"'):
        p.write_text(base.replace("contrast_scale = 1.0", f"contrast_scale = 1.0\nexponent = {bad}")
                     .replace('"layouts/paper-2024.json"', f'"{root / "lenses" / "layouts" / "paper-2024.json"}"'))
        with pytest.raises(UserError, match=r"\[profile\] exponent"):
            load_lens(p)
