"""Independent check with treams (multilayer T-matrix): point probe at r = 1.02 R, co-polar field; the model's
focal gain within 1.5 dB and E/H-plane HPBW within 4 deg of treams, for every profile and shipped lens and
for lenses 1.2 to 6 wavelengths across (a few cases by default, the full sweep with -m slow)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.optics import PatternConfig, cuts_db, hpbw_rad, params_from_spec
from wi2sar.optics.mie import n_max_for
from wi2sar.optics.params import OpticsParams, as_arrays
from wi2sar.spec import load_lens

pytest.importorskip("treams")
from wi2sar.optics.treams_ref import treams_cuts_db  # noqa: E402

LENSES = sorted((Path(__file__).resolve().parents[1] / "lenses").glob("*.toml"))
THETA = np.deg2rad(np.arange(0.0, 91.0, 1.5))  # the main lobe and first sidelobes: all HPBW < 90 deg
_cuts = jax.jit(cuts_db, static_argnums=2)


def _figures(g):
    th = jnp.asarray(THETA)
    return float(g[0][0]), float(np.degrees(hpbw_rad(th, g[0]))), float(np.degrees(hpbw_rad(th, g[1])))


def _check(p: OpticsParams):
    n_max = max(30, n_max_for(p.radius_m, p.freq_hz))  # padded so most cases share one compilation
    model = _figures(_cuts(as_arrays(p), jnp.asarray(THETA), PatternConfig(n_max=n_max, probe="point")))
    x = 2 * np.pi * p.freq_hz / 299_792_458.0 * 1.02 * p.radius_m
    ref = _figures(treams_cuts_db(p, THETA, n_shells=15, lmax=int(x + 4.05 * x ** (1 / 3) + 6)))
    assert abs(model[0] - ref[0]) < 1.5, (model, ref)
    assert abs(model[1] - ref[1]) < 4.0 and abs(model[2] - ref[2]) < 4.0, (model, ref)
    return model, ref


def _sized(wavelengths, **profile):
    r = 0.075
    return OpticsParams(radius_m=r, freq_hz=wavelengths * 299_792_458.0 / (2 * r), **profile)


@pytest.mark.parametrize("profile", ["ideal", "truncated", "spec"])
def test_default_lens_every_profile(profile):
    model, ref = _check(params_from_spec(load_lens(LENSES[1]), profile))
    if profile == "ideal":  # and treams reproduces the notes' table
        assert abs(ref[0] - 13.2) < 0.1


@pytest.mark.parametrize("path", [LENSES[0], LENSES[2]], ids=lambda p: p.stem)
def test_other_shipped_lenses(path):
    _check(params_from_spec(load_lens(path), "spec"))


@pytest.mark.parametrize("wavelengths", [1.2, 6.0])
def test_size_extremes(wavelengths):
    _check(_sized(wavelengths, floor=1.25))


@pytest.mark.slow
@pytest.mark.parametrize("path", LENSES, ids=lambda p: p.stem)
@pytest.mark.parametrize("profile", ["ideal", "truncated", "spec"])
def test_every_lens_every_profile(path, profile):
    _check(params_from_spec(load_lens(path), profile))


@pytest.mark.slow
@pytest.mark.parametrize("wavelengths", [1.2, 2.0, 3.0, 4.0, 5.0, 6.0])
@pytest.mark.parametrize("profile", [dict(), dict(floor=1.25), dict(contrast_scale=0.8),
                                     dict(floor=1.25, skin_m=5e-4, loss_tangent=0.01)])
def test_size_sweep(wavelengths, profile):
    _check(_sized(wavelengths, **profile))
