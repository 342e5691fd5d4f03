"""The prequential misfit (wi2sar.doa.consistency), the evidence the mission's locate gate reads: readings drawn
from the lens's own template, through the flight estimator, against the position a belief claims."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar import resources
from wi2sar.array import load_layout
from wi2sar.doa import estimator as est
from wi2sar.doa.consistency import Dispersion, misfit, predicted_body_dirs
from wi2sar.doa.finder import DirectionFinder
from wi2sar.doa.noise import flat_noise
from wi2sar.frames import rotation_from_euler
from wi2sar.template.format import load_template

FLOOR_DBM = -92.0


@pytest.fixture(scope="module")
def df():
    tpl = load_template(resources.template_path("wifi-5g-15cm-measured"))
    return DirectionFinder(tpl, load_layout(resources.layout_path("paper-2024")), noise=flat_noise(3.0))


def _orbit_packets(df, phone_ne, centre_ne, best_dbm, rng, k=200):
    """A drone circling centre_ne at 12 m, 30 m up, any heading, hears a phone on the ground at phone_ne: the
    template's gains with 3 dB noise, the best chain at best_dbm (k,), the rest censored under the floor."""
    a = np.linspace(0.0, 2 * np.pi, k)
    pos = np.c_[centre_ne[0] + 12 * np.cos(a), centre_ne[1] + 12 * np.sin(a), np.full(k, -30.0)]
    rot = np.asarray(rotation_from_euler(np.zeros(k), np.zeros(k), rng.uniform(0, 2 * np.pi, k)))
    v = np.c_[phone_ne[0] - pos[:, 0], phone_ne[1] - pos[:, 1], -pos[:, 2]]
    u = np.einsum("kji,kj->ki", rot, v / np.linalg.norm(v, axis=1, keepdims=True))
    g = np.asarray(est.beam_gains(df.table.beam, jnp.asarray(u, df.table.dirs.dtype)), float)
    y = g + rng.normal(0.0, 3.0, g.shape)
    y = np.maximum(y - y.max(axis=1, keepdims=True) + np.asarray(best_dbm)[:, None], FLOOR_DBM)
    _, pk = df.estimate_batch(y, rot, FLOOR_DBM)
    return np.asarray(pk.ll), rot, pos


def test_packets_contradict_a_position_they_did_not_come_from(df):
    """Circling over the phone, its packets agree with the position under the drone (misfit ~1.3 nats); circling
    a spot 220 m from it (a faint phone, 1-4 chains over the floor, that a fusion pinned under the drone), the same
    kind of evidence puts that spot ~15 nats below each packet's best direction -- and the phone's true position
    much less. This is the margin the mission's locate gate (wi2sar.mission.guide.MAX_MISFIT) stands on."""
    dirs = np.asarray(df.table.dirs, float)
    over, off_centre, off_truth = [], [], []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        ll, rot, pos = _orbit_packets(df, (0.0, 0.0), (0.0, 0.0), np.full(200, -50.0), rng)
        over.append(misfit(ll, dirs, predicted_body_dirs((0.0, 0.0), 0.0, rot, pos)).mean())
        ll, rot, pos = _orbit_packets(df, (0.0, 220.0), (0.0, 0.0), rng.uniform(-90.0, -84.0, 200), rng)
        off_centre.append(misfit(ll, dirs, predicted_body_dirs((0.0, 0.0), 0.0, rot, pos)).mean())
        off_truth.append(misfit(ll, dirs, predicted_body_dirs((0.0, 220.0), 0.0, rot, pos)).mean())
    # measured: over 1.25-1.38; 220 m off: 15.5-16.7 at the circled spot, 5.1-5.9 at the phone
    assert max(over) < 2.0, over
    assert min(off_centre) > 4.0 * max(over), off_centre
    assert max(t / c for t, c in zip(off_truth, off_centre, strict=True)) < 0.5, (off_truth, off_centre)


def test_the_dispersion_factor_is_the_recent_mean_misfit_over_e0():
    d = Dispersion(half_life=50.0)
    assert d.factor(0.5) == 1.0  # no packet yet
    d.add(np.full(400, 0.2))
    assert d.mean == pytest.approx(0.2) and d.factor(0.5) == 1.0  # never below 1
    d.add(np.full(400, 4.0))  # 8 half-lives later the old packets weigh 2^-8
    assert d.mean == pytest.approx(4.0 - 3.8 * 2 ** -8, rel=1e-3) and d.factor(0.5) == pytest.approx(d.mean / 0.5)
    d.add(np.array([np.nan, np.inf]))  # non-finite misfits are skipped
    assert np.isfinite(d.mean)
