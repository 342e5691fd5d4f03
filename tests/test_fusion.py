"""The ground-plane fusion (wi2sar.doa.fusion, DirectionFinder.track): the one-packet equivalence with the
single-packet estimator, convergence from a moving drone, the calibration of radius90 when the model is right,
grid moves that keep the posterior, diffusion, and the interpolation it reads packets through."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar import resources
from wi2sar.array import load_layout
from wi2sar.doa import estimator as est
from wi2sar.doa import fusion
from wi2sar.doa.finder import DirectionFinder
from wi2sar.doa.grid import fibonacci, interpolate, neighbour_table
from wi2sar.doa.noise import flat_noise
from wi2sar.frames import great_circle_rad, rotation_from_euler
from wi2sar.template.format import load_template


@pytest.fixture(scope="module")
def finder():
    tpl = load_template(resources.template_path("wifi-5g-15cm-measured"))
    lay = load_layout(resources.layout_path("paper-2024"))
    return tpl, lay


def _packets(df, phone_ne, pos, rng, sigma, yaw=None):
    """Readings (K, N) of a phone on the ground at phone_ne seen from drone positions pos (K, 3), level attitude,
    Gaussian noise sigma; rotations (K, 3, 3)."""
    k = len(pos)
    yaw = rng.uniform(0, 2 * np.pi, k) if yaw is None else yaw
    rot = rotation_from_euler(np.zeros(k), np.zeros(k), yaw)
    v = np.c_[phone_ne[0] - pos[:, 0], phone_ne[1] - pos[:, 1], -pos[:, 2]]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    u = np.einsum("kji,kj->ki", rot, v)  # body
    g = np.asarray(est.beam_gains(df.table.beam, jnp.asarray(u, df.table.dirs.dtype)), float)
    return g - 60.0 + rng.normal(0, sigma, g.shape), rot


def test_the_interpolation_reads_a_smooth_function_on_the_grid():
    dirs = fibonacci(941, -40.0)
    tab = neighbour_table(dirs, dtype=jnp.float64)
    f = lambda u: 3 * u[..., 0] - 2 * u[..., 1] * u[..., 2] + u[..., 2] ** 2  # noqa: E731
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 3))
    q[:, 2] = np.abs(q[:, 2])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    got = np.asarray(interpolate(tab, jnp.asarray(f(dirs)), jnp.asarray(q)))
    assert np.max(np.abs(got - f(q))) < 0.25  # smooth, O(grid spacing ~6 deg)
    assert np.median(np.abs(got - f(q))) < 0.05


def test_one_packet_gives_the_single_packet_answer(finder):
    """The prior is the estimator's (uniform in solid angle; depression prior flat here), so one packet fused is
    the single-packet posterior read on the ground: the same direction up to the two grids."""
    tpl, lay = finder
    prm = est.Params(temper=0.3, kappa=15.0)
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0), params=prm,
                         fusion_params=fusion.FusionParams(beta=0.3, look_weight=1.0, cell_m=4.0,
                                                                           size=101))
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(20):
        phone = rng.uniform(-60, 60, 2)
        pos = np.array([[0.0, 0.0, -40.0]])
        y, rot = _packets(df, phone, pos, rng, 3.0)
        single = df.estimate_one(y[0], rot[0])[3:6]
        out = df.track(0.0).add(y, rot, pos, 0.0)
        errs.append(np.degrees(great_circle_rad(single, out.u_world)))
    assert np.median(errs) < 3.0 and np.max(errs) < 8.0, errs


def test_a_still_phone_is_found_from_a_moving_drone(finder):
    """A drone flies a line 30 m up past a phone 40 m to the side, hearing it at 5 Hz with the model's own noise:
    the fused position converges on the phone, the radius shrinks with the evidence, the direction is sharp."""
    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0))
    rng = np.random.default_rng(2)
    phone = np.array([40.0, 25.0])
    tr = df.track(0.0)
    radii = []
    for k in range(60):  # 4 packets a tick, 60 ticks: the drone flies from (-60, 0) to (120, 0) at 3 m/s
        t = 0.2 * np.arange(4) + 1.0 * k
        pos = np.c_[-60 + 3.0 * t, np.zeros(4), np.full(4, -30.0)]
        y, rot = _packets(df, phone, pos, rng, 3.0)
        out = tr.add(y, rot, pos, float(t[-1]))
        if k in (5, 20, 59):
            radii.append(tr.radius_m(0.9))
    err = np.linalg.norm(out.mean_ne - phone)
    truth_dir = np.r_[phone - pos[-1, :2], 30.0]
    assert err < 3.0, (out.mean_ne, phone)
    assert radii[0] > radii[1] > radii[2] and radii[2] < 6.0, radii
    assert np.degrees(great_circle_rad(out.u_world, truth_dir / np.linalg.norm(truth_dir))) < 4.0
    assert out.packets == 240 and float(tr.state.cell_m) < 10.0  # the grid zoomed in on it


def test_packets_heard_on_no_antenna_add_nothing_and_do_not_move_the_drone(finder):
    """Packets heard on no antenna (NaN readings) are skipped wherever they fall in an update -- first, between,
    last: a track fed only them stays empty, and with heard ones among them the posterior, the estimate and the
    last drone position are those of the heard packets alone."""
    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0))
    rng = np.random.default_rng(5)
    pos = np.c_[np.linspace(-40, 40, 5), np.zeros(5), np.full(5, -30.0)]
    y, rot = _packets(df, np.array([30.0, 20.0]), pos, rng, 3.0)
    deaf = np.full_like(y, np.nan)
    mixed, heard = df.track(0.0), df.track(0.0)
    assert mixed.add(deaf[:2], rot[:2], pos[:2], 0.5) is None and mixed.state is None  # nothing heard yet
    keep = np.array([1, 3])
    y_mixed = np.where(np.isin(np.arange(5), keep)[:, None], y, np.nan)  # heard: packets 1 and 3 of 0..4
    a = mixed.add(y_mixed, rot, pos, 1.0)
    b = heard.add(y[keep], rot[keep], pos[keep], 1.0)
    assert a.packets == b.packets == 2
    np.testing.assert_array_equal(np.asarray(mixed.state.logp), np.asarray(heard.state.logp))
    np.testing.assert_array_equal(a.mean_ne, b.mean_ne)
    np.testing.assert_array_equal(mixed.last_drone_ned, pos[3])  # the last heard, not the last sent
    assert mixed.add(deaf[:1], rot[:1], pos[4:], 2.0) is a  # a lone deaf packet: the previous estimate, unchanged
    np.testing.assert_array_equal(mixed.last_drone_ned, pos[3])


def test_a_track_keeps_the_finders_dtype_under_x64(finder):
    """The tests run with x64 on, as every ``wi2sar`` process does: a track fed float64 drone positions keeps the
    finder's float32 in every leaf of its state (a float64 state made every step float64, twice the time), and its
    first estimate is the float64 state's to float32 precision."""
    import jax

    assert jax.config.jax_enable_x64
    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0))
    rng = np.random.default_rng(11)
    pos = np.c_[np.linspace(-40, 40, 6), np.linspace(0, 30, 6), np.full(6, -30.0)]  # float64
    y, rot = _packets(df, np.array([30.0, 20.0]), pos, rng, 3.0)
    tr = df.track(0.0)
    for k in range(6):
        e = tr.add(y[k:k + 1], rot[k:k + 1], pos[k:k + 1], float(k))
    floats = [leaf for leaf in jax.tree_util.tree_leaves(tr.state) if jnp.issubdtype(leaf.dtype, jnp.floating)]
    assert floats and all(leaf.dtype == df.np_dtype for leaf in floats), [leaf.dtype for leaf in floats]
    st64 = fusion.init(pos[0, :2], pos[0], 0.0, 0.0, df.noise.prior_bins_deg, df.noise.prior_logp,
                       df.fusion_params.cell_m, df.fusion_params.size)  # the old way: float64 positions
    assert st64.logp.dtype == jnp.float64
    _, pk = df.estimate_batch(y[:1], rot[:1])
    rows = fusion.packet_rows(np.asarray(pk.ll), rot[:1], pos[:1], np.asarray(pk.n_heard), 0.0, df.np_dtype)
    _, packed = fusion.step(st64, df.table.neigh, rows, df.fusion_params)
    first = df.track(0.0).add(y[:1], rot[:1], pos[:1], 0.0)
    f64, _ = fusion.unpack(packed)
    np.testing.assert_allclose(first.mean_ne, f64.mean_ne, atol=1e-3)
    assert e.packets == 6


def test_padding_rows_leave_a_step_bit_for_bit_as_at_its_own_size(finder):
    """A step of 2..8 packets padded to 8 with unheard rows (Track's padding: one trace per size at startup, so 3
    and 4 have none of their own) gives the posterior and summary of the same packets at their own size, bit for
    bit. (XLA computes the 32-row step's packets in another order: 8 packets there agree to float32 rounding.)"""
    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0))
    rng = np.random.default_rng(11)
    pos = np.c_[np.linspace(-60, 60, 9), np.linspace(10, -10, 9), np.full(9, -30.0)]
    y, rot = _packets(df, np.array([25.0, -15.0]), pos, rng, 3.0)
    _, pk = df.estimate_batch(y, rot)
    rows = fusion.packet_rows(np.asarray(pk.ll), rot, pos, np.asarray(pk.n_heard), 4.0, df.np_dtype)
    start = fusion.init(pos[0, :2], pos[0], 0.0, 0.0, df.noise.prior_bins_deg, df.noise.prior_logp,
                        df.fusion_params.cell_m, df.fusion_params.size)
    for k, pad in ((2, 8), (3, 8), (4, 8)):
        own = fusion.step(start, df.table.neigh, rows[:k], df.fusion_params)
        padded = fusion.step(start, df.table.neigh, np.concatenate([rows[:k], np.zeros((pad - k, rows.shape[1]),
                                                                                       rows.dtype)]),
                             df.fusion_params)
        np.testing.assert_array_equal(np.asarray(own[0].logp), np.asarray(padded[0].logp), err_msg=f"{k} in {pad}")
        np.testing.assert_array_equal(np.asarray(own[1]), np.asarray(padded[1]), err_msg=f"{k} in {pad}")


def test_several_targets_fused_together_are_each_as_fused_alone(finder):
    """fuse_tracks / radii_m (every target's step dispatched before any is read) give each target the posterior,
    estimate and radius90 of its own add_packets / radius_m, bit for bit: three phones over 12 updates, one of them
    deaf (skipped, its estimate kept), one track fed from its first packet."""
    from wi2sar.doa.finder import fuse_tracks, radii_m

    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0))
    rng = np.random.default_rng(4)
    phones = [np.array([40.0, 25.0]), np.array([-30.0, 60.0]), np.array([10.0, -45.0])]
    alone, together = [df.track(0.0) for _ in phones], [df.track(0.0) for _ in phones]
    for k in range(12):
        ups = []
        for i, phone in enumerate(phones):
            n = 1 + (k + i) % 3
            t = 0.2 * np.arange(n) + 1.0 * k
            pos = np.c_[-60 + 3.0 * t, 5.0 * i + np.zeros(n), np.full(n, -30.0)]
            y, rot = _packets(df, phone, pos, rng, 3.0)
            if (k, i) == (5, 1):
                y[:] = np.nan  # a deaf update
            _, pk = df.estimate_batch(y, rot)
            ups.append((est.Packet(*(np.asarray(x) for x in pk)), rot, pos, float(t[-1])))
        want = [tr.add_packets(*u) for tr, u in zip(alone, ups, strict=True)]
        got = fuse_tracks([(tr, *u) for tr, u in zip(together, ups, strict=True)])
        if k == 5:  # the deaf update: its target's previous estimate, the same object
            assert got[1] is together[1].latest and got[1].t_s < 5.0
        for a, b, ta, tb in zip(want, got, alone, together, strict=True):
            assert a.packets == b.packets and a.t_s == b.t_s
            np.testing.assert_array_equal(a.mean_ne, b.mean_ne)
            np.testing.assert_array_equal(a.u_world, b.u_world)
            np.testing.assert_array_equal(np.asarray(ta.state.logp), np.asarray(tb.state.logp))
        assert radii_m(together) == [tr.radius_m(0.9) for tr in alone]
    assert all(tr.latest.packets > 12 for tr in together)


def test_the_look_prior_repeated_in_every_packet_biases_a_distant_shallow_phone(finder):
    """A drone flies a straight line 25 m up past a phone 110 m to the side (<= 13 deg down: outside every
    antenna's cap, the array looks >= 30 deg down), the receivers' floor 12 dB under the best chain censored. The
    likelihood alone (look_weight 0: the exact posterior of the model that drew the readings) finds the phone, and so
    does the shipped half weight; the whole look prior, repeated in every packet, draws the fused position toward
    the antennas' boresights: it follows the drone, far from the phone."""
    tpl, lay = finder
    mean_err = {}
    for w in (0.0, fusion.DEFAULT_FUSION.look_weight, 1.0):
        errs = []
        for seed in range(4):
            df = DirectionFinder(tpl, lay, noise=flat_noise(3.0), fusion_params=fusion.FusionParams(look_weight=w))
            rng = np.random.default_rng(seed)
            phone = np.array([0.0, 110.0])
            tr = df.track(0.0)
            for k in range(120):  # 3 m/s north from 180 m south of it to 180 m north, 4 packets a second
                pos = np.tile([-180.0 + 3.0 * k, 0.0, -25.0], (4, 1))
                y, rot = _packets(df, phone, pos, rng, 3.0)
                y = np.maximum(y - y.max(axis=1, keepdims=True) - 80.0, -92.0)
                tr.add(y, rot, pos, float(k), floor_dbm=-92.0)
            errs.append(np.linalg.norm(tr.latest.mean_ne - phone))
        mean_err[w] = float(np.mean(errs))
    e = list(mean_err.values())  # measured: 3.6, 4.3 and 176 m
    assert e[0] < 8.0 and e[1] < 10.0 and e[2] > 50.0, mean_err


def test_radius90_holds_the_truth_nine_times_in_ten_when_the_model_is_right(finder):
    """Untempered (beta 1, no look prior), readings from the very model with its noise: the posterior is the exact
    Bayesian one up to the grid, so the truth falls inside radius90 about 90 % of the time."""
    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0),
                         fusion_params=fusion.FusionParams(beta=1.0, look_weight=0.0, outlier=0.0))
    rng = np.random.default_rng(3)
    inside = []
    for _ in range(40):
        phone = rng.uniform(-40, 40, 2)
        tr = df.track(0.0)
        start = rng.uniform(-50, 50, 2)
        head = rng.uniform(0, 2 * np.pi)
        for k in range(6):
            t = 0.5 * np.arange(3) + 1.5 * k
            pos = np.c_[start[0] + 2 * t * np.cos(head), start[1] + 2 * t * np.sin(head), np.full(3, -35.0)]
            y, rot = _packets(df, phone, pos, rng, 3.0)
            out = tr.add(y, rot, pos, float(t[-1]))
        inside.append(np.linalg.norm(out.mean_ne - phone) <= tr.radius_m(0.9))
    assert 0.78 <= np.mean(inside) <= 0.98, np.mean(inside)


def test_radius90_of_a_one_cell_posterior_holds_the_cell():
    """All the mass in one cell: the target is anywhere in that cell, so radius90 must reach the 90 % quantile of
    the distance from the cell's centre of a point uniform in it (sampled here), not the cells' rms."""
    size, cell = 9, 1.25
    logp = np.full((size, size), -1e4)
    logp[size // 2, size // 2] = 0.0
    st = fusion.FusionState(jnp.asarray(logp), jnp.zeros(2), jnp.asarray(cell), jnp.asarray(0.0), jnp.asarray(0.0),
                            jnp.asarray(1))
    pts = np.random.default_rng(0).uniform(-cell / 2, cell / 2, (200000, 2))
    q90 = np.percentile(np.linalg.norm(pts, axis=1), 90)  # 0.535 x cell
    r = fusion.radius_m(st, np.zeros(2), 0.9)
    assert q90 <= r <= 1.3 * q90, (r, q90)


@pytest.mark.parametrize("mu_cells, sd_cells, cell", [((0.3, -0.2), 4.0, 10.0), ((12.4, -11.7), 0.35, 1.25)])
def test_the_summary_is_the_posteriors_moments(mu_cells, sd_cells, cell):
    """Mean, covariance (plus a cell's own spread, cell^2 / 12), outer-ring mass, largest cell and mean direction of
    a float32 state, against the same moments in float64 taken the plain way (central, in metres); the second case
    is the raw moments' worst: a posterior a third of a cell wide, 12 cells off the centre, in 1.25 m cells."""
    size = 49
    center = np.array([1234.0, -567.0])
    k = np.arange(size) - size // 2
    c = center + cell * np.stack(np.meshgrid(k, k, indexing="ij"), -1)
    mu = center + cell * np.asarray(mu_cells)
    cv = (sd_cells * cell) ** 2 * np.array([[1.0, 0.5], [0.5, 0.8]])
    d = c - mu
    lp = -0.5 * np.einsum("ijk,kl,ijl->ij", d, np.linalg.inv(cv), d)
    lp -= np.log(np.exp(lp - lp.max()).sum()) + lp.max()
    drone = np.array([1200.0, -600.0, -40.0])
    st = fusion.FusionState(jnp.asarray(lp, jnp.float32), jnp.asarray(center, jnp.float32), jnp.float32(cell),
                            jnp.float32(0.0), jnp.float32(0.0), jnp.int32(1))
    s = fusion.summary(st, jnp.asarray(drone, jnp.float32))
    p = np.exp(lp)
    mean = np.einsum("ij,ijk->k", p, c)
    dc = c - mean
    cov = np.einsum("ij,ijk,ijl->kl", p, dc, dc) + np.eye(2) * cell**2 / 12.0
    v = np.concatenate([c - drone[:2], np.full((size, size, 1), -drone[2])], -1)
    mv = np.einsum("ij,ijk->k", p, v / np.linalg.norm(v, axis=-1, keepdims=True))
    ring = np.ones((size, size), bool)
    ring[1:-1, 1:-1] = False
    np.testing.assert_allclose(np.asarray(s.mean_ne), mean, atol=2e-3 * cell)
    np.testing.assert_allclose(np.asarray(s.cov_ne), cov, rtol=2e-3, atol=1e-3 * cell**2)
    np.testing.assert_allclose(float(s.border), p[ring].sum(), rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(float(s.peak), p.max(), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(s.u_world), mv / np.linalg.norm(mv), atol=1e-5)
    np.testing.assert_allclose(float(s.quality), np.linalg.norm(mv), rtol=1e-5)


def test_regrid_keeps_the_posterior():
    size = 81
    st = fusion.FusionState(jnp.zeros((size, size)), jnp.asarray([10.0, -5.0]), jnp.asarray(4.0), jnp.asarray(0.0),
                            jnp.asarray(0.0), jnp.asarray(0))
    c = np.asarray(fusion.cells_ne(st))
    mu, cov = np.array([22.0, 3.0]), np.array([[60.0, 20.0], [20.0, 30.0]])
    d = c - mu
    lp = -0.5 * np.einsum("ijk,kl,ijl->ij", d, np.linalg.inv(cov), d)
    st = st._replace(logp=jnp.asarray(lp - np.log(np.exp(lp).sum())))
    s0 = fusion.summary(st, jnp.asarray([0.0, 0.0, -30.0]))
    for center, cell in (([20.0, 0.0], 2.0), ([25.0, 5.0], 8.0)):
        s1 = fusion.summary(fusion.regrid(st, jnp.asarray(center), cell), jnp.asarray([0.0, 0.0, -30.0]))
        np.testing.assert_allclose(np.asarray(s1.mean_ne), np.asarray(s0.mean_ne), atol=0.15 * cell)
        np.testing.assert_allclose(np.asarray(s1.cov_ne), np.asarray(s0.cov_ne), rtol=0.08, atol=0.2 * cell**2)
    np.testing.assert_allclose(np.asarray(s0.mean_ne), mu, atol=0.05)


def test_regrid_is_bilinear_resampling_as_scipy_reads_it():
    """The grid move's resampling (separable hat-function products) against scipy's linear interpolation of the
    same probabilities at the new cells' centres, zooming in, out and re-centring; cells the old grid did not
    cover get its smallest probability."""
    from scipy.interpolate import RegularGridInterpolator

    size = 49
    rng = np.random.default_rng(3)
    lp = rng.normal(0.0, 2.0, (size, size))
    st = fusion.FusionState(jnp.asarray(lp - np.log(np.exp(lp).sum())), jnp.asarray([40.0, -15.0]),
                            jnp.asarray(5.0), jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(0))
    k = (np.arange(size) - size // 2) * 5.0
    p = np.exp(np.asarray(st.logp, float))
    read = RegularGridInterpolator((40.0 + k, -15.0 + k), p, bounds_error=False, fill_value=p.min())
    for center, cell in (([52.0, -3.5], 2.5), ([10.3, 30.7], 10.0), ([47.3, -21.9], 5.0)):
        new = fusion.regrid(st, jnp.asarray(center), cell)
        kn = (np.arange(size) - size // 2) * cell
        q = read(np.stack(np.meshgrid(center[0] + kn, center[1] + kn, indexing="ij"), axis=-1))
        np.testing.assert_allclose(np.exp(np.asarray(new.logp, float)), q / q.sum(), rtol=1e-4, atol=1e-9)
        np.testing.assert_allclose(np.asarray(new.center_ne), center)
        assert float(new.cell_m) == cell


def test_diffusion_lets_a_walking_target_spread():
    size = 81
    st = fusion.FusionState(jnp.zeros((size, size)), jnp.zeros(2), jnp.asarray(2.0), jnp.asarray(0.0),
                            jnp.asarray(0.0), jnp.asarray(1))
    c = np.asarray(fusion.cells_ne(st))
    lp = -0.5 * np.sum(c**2, axis=-1) / 9.0  # variance 9 m^2 per axis
    st = st._replace(logp=jnp.asarray(lp))
    blurred = fusion._blur(st.logp, jnp.asarray(np.sqrt(2.0 * 8.0) / 2.0))  # q = 2 m^2/s for 8 s
    s = fusion.summary(st._replace(logp=blurred - np.log(np.exp(np.asarray(blurred)).sum())), jnp.zeros(3) - 1.0)
    var = float(np.asarray(s.cov_ne)[0, 0]) - 2.0**2 / 12.0
    assert var == pytest.approx(9.0 + 16.0, rel=0.05)


def test_the_grid_rule_reads_the_largest_eigenvalue_as_lapack_does():
    """The zoom rule's spread: the closed-form largest eigenvalue of the 2 x 2 covariance against LAPACK's (numpy
    eigvalsh) on random symmetric positive semi-definite matrices, round and thin ones, and a diagonal one."""
    rng = np.random.default_rng(3)
    a = rng.normal(0, 1, (200, 2, 2)) * rng.uniform(0.01, 30.0, (200, 1, 1))
    c = np.concatenate([a @ np.swapaxes(a, 1, 2), [np.diag([4.0, 4.0]), np.diag([0.0, 9.0])]])
    ours = np.array([float(fusion._max_eig(jnp.asarray(m))) for m in c])
    np.testing.assert_allclose(ours, np.linalg.eigvalsh(c)[:, -1], rtol=1e-9, atol=1e-9)


def test_the_small_kernel_compile_options_change_speed_not_results(finder):
    """The fusion step compiled with XLA:CPU's YNNPACK fusions off (wi2sar.doa.xla_options) gives the numbers of
    the same step compiled with XLA's defaults; an option this XLA does not know is dropped, not an error."""
    import jax

    from wi2sar.doa.xla_options import supported

    assert supported((("xla_cpu_no_such_option_anywhere", "1"),)) == {}
    tpl, lay = finder
    df = DirectionFinder(tpl, lay, noise=flat_noise(3.0))
    rng = np.random.default_rng(5)
    pos = np.c_[rng.uniform(-40, 40, 4), rng.uniform(-40, 40, 4), np.full(4, -30.0)]
    rss, rot = _packets(df, np.array([15.0, -10.0]), pos, rng, 2.0)
    _, pk = df.estimate_batch(rss, rot)
    st = fusion.init(pos[0, :2], pos[0], 0.0, 0.0, df.noise.prior_bins_deg, df.noise.prior_logp, 10.0, 49)
    args = (st, df.table.neigh, fusion.packet_rows(np.asarray(pk.ll), rot, pos, np.asarray(pk.n_heard), 1.0,
                                                   np.float32))
    p = df.fusion_params
    ours = fusion.step(*args, params=p)
    plain = jax.jit(fusion.step._fun, static_argnames=("params",))(*args, params=p)
    np.testing.assert_allclose(np.asarray(ours[1]), np.asarray(plain[1]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ours[0].logp), np.asarray(plain[0].logp), rtol=1e-5, atol=1e-4)


def test_the_compile_option_check_is_kept_in_the_cache(tmp_path, monkeypatch):
    """XLA's answer on the small-kernel options is kept (per jaxlib): a later process reads it without compiling."""
    import jax

    from wi2sar.doa import xla_options

    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    good, bad = tuple(sorted(xla_options.SMALL_KERNELS.items())), (("xla_cpu_no_such_option_anywhere", "1"),)
    xla_options.supported.cache_clear()
    try:
        first = xla_options.supported(good), xla_options.supported(bad)
        assert first[1] == {} and len(list((tmp_path / "xla-options").glob("*.txt"))) == 2
        xla_options.supported.cache_clear()

        compiled = []

        def no_compiling(*a, **k):
            compiled.append(a)
            raise RuntimeError("compiled again")

        monkeypatch.setattr(jax, "jit", no_compiling)
        assert (xla_options.supported(good), xla_options.supported(bad)) == first and compiled == []
    finally:
        xla_options.supported.cache_clear()
