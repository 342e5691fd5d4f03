"""Channel model: the fit to the artifact's Fig. 10 data, Weissberger's closed form, shadowing statistics."""

import numpy as np
import pytest

from wi2sar.sim import channel as ch
from wi2sar.sim.channel_fit import fit_air, fit_ground


@pytest.fixture(scope="module")
def fig10(ae):
    return ae / "data" / "fig10_ll_effectiveness"


def test_ground_fit_residual_and_lens_gain(fig10):
    g = fit_ground(fig10)
    assert g.n_points == 35
    assert g.rms_db < 3.0  # the table's integers scatter about 2.4 dB around one log-distance line
    assert 8.0 < g.lens_gain_db < 10.5  # the paper: "an RSS gain of about 10 dB"
    assert 1.5 < g.exponent < 2.2
    # the point the bare antenna lost (384 m at 1 dBm) is predicted below the -92 dBm floor
    d, tx, _ = g.lost[0]
    assert tx - g.pl_1m_db - 10 * g.exponent * np.log10(d) < -92


def test_air_fit_reproduces_working_ranges(fig10):
    g = fit_ground(fig10)
    a = fit_air(fig10, g.lens_gain_db, 5.0)
    assert a.rms_log_ratio < 0.05  # four ranges within about 5 %
    for key, r in a.measured.items():
        assert abs(a.predicted[key] / r - 1) < 0.06, key
    assert a.nlos_excess_db > 5  # NLoS costs foliage loss


def test_shipped_defaults_are_the_fit(fig10):
    g = fit_ground(fig10)
    a = fit_air(fig10, g.lens_gain_db, 5.0)
    p = ch.DEFAULT_PARAMS
    assert p.lens_gain_db == pytest.approx(g.lens_gain_db, abs=0.02)
    assert p.air_exponent == pytest.approx(a.air_exponent, abs=0.01)
    assert p.air_pl_1m_db == pytest.approx(a.air_pl_1m_db, abs=0.05)
    lens = ch.working_range_m(15.0, -92.0, lens=True)
    bare = ch.working_range_m(15.0, -92.0, lens=False)
    assert lens == pytest.approx(a.measured[("LoS", "with_ll")], rel=0.05)
    assert bare == pytest.approx(a.measured[("LoS", "without_ll")], rel=0.05)


def test_weissberger_closed_form_and_inverse():
    # Weissberger: 1.33 f^0.284 d^0.588 for 14 <= d <= 400 m (f in GHz); 0.45 f^0.284 d below 14 m
    assert ch.weissberger_db(5e9, 100.0) == pytest.approx(1.33 * 5**0.284 * 100**0.588)
    assert ch.weissberger_db(2.4e9, 10.0) == pytest.approx(0.45 * 2.4**0.284 * 10)
    for d in (3.0, 20.0, 250.0):
        assert ch.weissberger_depth_m(5e9, ch.weissberger_db(5e9, d)) == pytest.approx(d, rel=1e-9)


def test_foliage_depth_geometry():
    # straight down through an 8 m canopy: 8 m of foliage; at 30 deg depression: 16 m
    assert ch.foliage_depth_m(np.array([0.0, 0.0, 40.0]), 8.0) == pytest.approx(8.0)
    rel = np.array([40 / np.tan(np.radians(30)), 0.0, 40.0])
    assert ch.foliage_depth_m(rel, 8.0) == pytest.approx(16.0)


def test_shadowing_field_statistics_and_correlation():
    rng = np.random.default_rng(0)
    f = ch.ShadowField(rng, 6.0, 20.0, 500.0)
    xs = rng.uniform(-400, 400, size=(4000, 2))
    v = f(xs[:, 0], xs[:, 1])
    assert 4.5 < np.std(v) < 7.5
    near = f(xs[:, 0] + 2.0, xs[:, 1])
    far = f(xs[:, 0] + 200.0, xs[:, 1])
    assert np.corrcoef(v, near)[0, 1] > 0.8
    assert abs(np.corrcoef(v, far)[0, 1]) < 0.2


def test_rician_mean_power_and_quantization():
    rng = np.random.default_rng(1)
    x = ch.rician_db(rng, 6.0, (200_000,))
    assert np.mean(10 ** (x / 10)) == pytest.approx(1.0, rel=0.02)
    q = ch.quantize_dbm(np.array([-50.4, -80.0, -95.0, -200.0]), -95.0, 1.0)
    assert q.tolist() == [-50, -80, -92, -95]  # signal + noise power: equal powers read 3 dB up, none reads the floor
    assert ch.decode_prob(-92.0, -92.0) == pytest.approx(0.5)


def _receive_one_packet(rss, groups, u, sens, width, floor, quant, drop):
    """The per-packet, per-NIC receiver written out in scalar Python (what the world did packet by packet)."""
    import math

    out = []
    for j, idx in enumerate(groups):
        chains = [rss[i] for i in idx]
        x = (max(chains) - sens) / width
        decoded = u[j, 0] < 1.0 / (1.0 + math.exp(-min(max(x, -60.0), 60.0)))
        q = [int(min(max(round(10 * math.log10(10 ** (c / 10) + 10 ** (floor / 10)) / quant) * quant, -127), 0))
             for c in chains]
        if u[j, 1] < drop:
            q[int(u[j, 2] * len(q))] = ch.MISSING_DBM
        out.append((decoded, q, 0.0001 + 0.0019 * u[j, 2]))
    return out


def test_vectorized_receiver_is_the_per_packet_receiver():
    """Block receiver (packet_draws + receive) == the scalar per-packet rules, uneven NICs (2, 3, 1 chains)."""
    rng = np.random.default_rng(4)
    groups = [[0, 1], [2, 3, 4], [5]]
    n_chains = [len(g) for g in groups]
    idx = np.array([g + [g[0]] * (3 - len(g)) for g in groups])
    sens, width, floor, quant = -92.0, 1.0, -95.0, 1.0
    fade = ch.rician_db(rng, 3.0, (1, 3000, 6))
    u = rng.random((3000, 3, 3))
    d = ch.packet_draws(fade, u, n_chains, chain_drop=0.15)
    rss = rng.uniform(-100.0, -80.0, (3000, 6)) + d.fade_db[0]
    decoded, q = ch.receive(rss, idx, d.decode_logit, d.drop, sens, width, floor, quant)
    for k in range(3000):
        one = _receive_one_packet(rss[k], groups, u[k], sens, width, floor, quant, 0.15)
        for j, (dec, qj, t_off) in enumerate(one):
            margin = (rss[k, groups[j]].max() - sens) / width
            if abs(d.decode_logit[k, j] - margin) > 1e-9:  # not on the float edge of the logistic
                assert bool(decoded[k, j]) == dec
            assert q[k, j, :len(groups[j])].tolist() == qj
            assert (q[k, j, len(groups[j]):] == ch.MISSING_DBM).all()  # padding reads as missing
            assert d.t_off_s[k, j] == pytest.approx(t_off)
    assert 0.12 < (q[:, 0, :2] == ch.MISSING_DBM).any(-1).mean() < 0.18  # 15 % one-chain reports


def test_packet_draws_fading_is_rician():
    """Bulk fading keeps the Rician statistics: mean power 1, and the K factor from the power's moments."""
    d = ch.draw_packets(np.random.default_rng(2), [3.0, 9.0], 10, np.array([2] * 5), 20_000)
    for k, f in zip((3.0, 9.0), d.fade_db, strict=True):
        p = 10 ** (f.ravel() / 10)
        assert np.mean(p) == pytest.approx(1.0, rel=0.01)
        k_lin = 10 ** (k / 10)
        assert np.var(p) == pytest.approx((1 + 2 * k_lin) / (1 + k_lin) ** 2, rel=0.03)


def test_beam_table_cache_returns_the_computed_table(tmp_path, monkeypatch):
    from wi2sar.template.format import Template

    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    theta, phi = np.linspace(0.0, 180.0, 37), np.arange(0.0, 360.0, 10.0)
    gain = 8.0 - 20.0 * (theta[None, :] / 180.0) ** 2 + 0.5 * np.cos(np.radians(phi))[:, None]
    tpl = Template(theta, phi, gain, {})
    look = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    first = ch.Beam(look, tpl, step_deg=5.0)
    assert list((tmp_path / "beam").glob("*.npz"))
    again = ch.Beam(look, tpl, step_deg=5.0)
    assert np.array_equal(first.table, again.table)
    assert np.array_equal(first.table, ch._beam_table(tpl, look, np.radians(5.0)))
    other = ch.Beam(look[::-1], tpl, step_deg=5.0)  # a different layout is a different table
    assert not np.array_equal(other.table, first.table)


def test_world_lens_error_is_the_chamber_scatter_and_spreads_like_the_flights(root, flight_subset):
    """The simulated lens's beam error is the chamber sweep's scatter about its smooth fit (not a tuned number), and
    the readings it gives scatter about the template as the real flights' do (an independent check)."""
    from wi2sar import resources
    from wi2sar.sim.fidelity import residual_spread
    from wi2sar.sim.lens import chamber_scatter
    from wi2sar.sim.scenario import Radio
    from wi2sar.template.format import load_template

    cs = chamber_scatter(resources.chamber_sheet())
    r = Radio()
    assert r.beam_error_db == pytest.approx(cs["correlated_db"], abs=0.1)
    assert r.beam_error_corr_deg == pytest.approx(cs["corr_deg"], abs=1.0)
    spreads = residual_spread(flight_subset, load_template(root / "templates" / "wifi-5g-15cm-measured.npz"),
                              seeds=2)
    assert len(spreads) == 2
    for s in spreads:
        assert 3.0 < s["real_db"] < 4.5
        assert abs(s["simulated_db"] - s["real_db"]) < 0.4, s


def test_lens_error_field_has_the_exponential_kernel_it_draws_from():
    """sim.lens.error_field (random Fourier features of exp(-chord / corr)) against the kernel in closed form: the
    field's variance is std_db^2 and its correlation at chord distances 0.1-1.0 rad follows exp(-chord / corr),
    pooled over 60 independent fields (antennas); and it is one draw per seed."""
    from wi2sar.frames import dir_from_azel
    from wi2sar.sim.lens import error_field

    rng = np.random.default_rng(2)
    u = dir_from_azel(rng.uniform(0, 2 * np.pi, 1500), np.arcsin(rng.uniform(-1, 1, 1500)))
    corr_deg, std = 25.0, 3.0
    f = error_field(u, 60, std, corr_deg, seed=4, features=2048)  # (1500, 60)
    assert f.shape == (1500, 60)
    assert np.std(f) == pytest.approx(std, rel=0.1)
    chord = np.linalg.norm(u[:, None] - u[None], axis=-1)
    iu = np.triu_indices(len(u), 1)
    d, prod = chord[iu], (f @ f.T)[iu] / (f.shape[1] * std**2)
    for lo, hi in [(0.08, 0.12), (0.2, 0.25), (0.4, 0.45), (0.9, 1.0)]:
        m = (d > lo) & (d <= hi)
        assert np.mean(prod[m]) == pytest.approx(np.exp(-np.mean(d[m]) / np.radians(corr_deg)), abs=0.08)
    np.testing.assert_array_equal(error_field(u[:5], 3, std, corr_deg, seed=4), error_field(u[:5], 3, std, corr_deg,
                                                                                              seed=4))
    assert not np.allclose(error_field(u[:5], 3, std, corr_deg, seed=4), error_field(u[:5], 3, std, corr_deg, seed=5))
