"""Causal world-frame fusion: synthetic targets with known truth, attitude changes, causality and resets."""

import jax.numpy as jnp
import numpy as np
import pytest

from wi2sar.doa import fusion as F
from wi2sar.frames import great_circle_rad, rotation_from_euler, world_dir_from_bearing


def _noisy(v, n, spread_rad, rng):
    """n noisy unit vectors around v (approximately Gaussian tangent noise)."""
    x = v + rng.normal(0, spread_rad, (n, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_fusion_beats_single_snapshots_on_a_fixed_target():
    rng = np.random.default_rng(1)
    grid = F.make_grid(1500)
    truth = world_dir_from_bearing(np.radians(70.0), np.radians(35.0))
    obs = _noisy(truth, 30, 0.35, rng)
    lls = np.stack([np.asarray(F.estimate_loglik(jnp.asarray(o), 3.0, grid)) for o in obs])
    est = F.run_tracks(lls, np.arange(30.0), np.zeros(30), np.zeros(30, int), grid, F.FusionParams())
    err_single = np.degrees(great_circle_rad(obs, truth[None]))
    err_fused = np.degrees(great_circle_rad(est, truth[None]))
    assert np.median(err_fused[10:]) < 0.5 * np.median(err_single[10:])


def test_attitude_is_used_in_full_not_yaw_alone():
    """The snapshot likelihood lives in the body frame; with 25-deg roll/pitch the world fusion stays on target."""
    rng = np.random.default_rng(2)
    grid = F.make_grid(2000)
    truth = world_dir_from_bearing(np.radians(200.0), np.radians(30.0))
    n = 20
    eul = np.stack([rng.uniform(-25, 25, n), rng.uniform(-25, 25, n), rng.uniform(0, 360, n)], 1)
    rot = rotation_from_euler(*np.radians(eul).T)
    quat = np.stack([_quat(r) for r in rot])
    lls = []
    for k in range(n):
        u_b = rot[k].T @ truth  # what the body-frame estimator sees
        body = np.asarray(F.body_dirs(grid, quat[k]))  # (K, 3) world grid seen from the body
        lls.append(8.0 * body @ u_b)
    est = F.run_tracks(np.stack(lls), np.arange(n, dtype=float), np.zeros(n), np.zeros(n, int), grid,
                       F.FusionParams())
    assert np.degrees(great_circle_rad(est[-1], truth)) < 3.0
    # yaw alone would put the evidence in the wrong place: the same likelihoods read with a level attitude
    lvl = [np.asarray(F.body_dirs(grid, _quat(rotation_from_euler(0.0, 0.0, np.radians(e[2]))))) @ (r.T @ truth)
           for e, r in zip(eul, rot, strict=True)]
    est_yaw = F.run_tracks(8.0 * np.stack(lvl), np.arange(n, dtype=float), np.zeros(n), np.zeros(n, int), grid,
                           F.FusionParams())
    assert np.degrees(great_circle_rad(est_yaw[-1], truth)) > np.degrees(great_circle_rad(est[-1], truth))


def _quat(r):
    w = np.sqrt(max(1e-12, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    return np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])


def test_causal_and_reset_on_gap_or_new_track():
    rng = np.random.default_rng(3)
    grid = F.make_grid(800)
    lls = rng.normal(0, 3, (12, grid.dirs.shape[0]))
    t = np.arange(12.0)
    track = np.zeros(12, int)
    full = F.run_tracks(lls, t, np.zeros(12), track, grid, F.FusionParams())
    future = lls.copy()
    future[8:] = rng.normal(0, 3, (4, grid.dirs.shape[0]))
    prefix = F.run_tracks(future, t, np.zeros(12), track, grid, F.FusionParams())
    np.testing.assert_array_equal(full[:8], prefix[:8])  # rows never see later packets
    assert not np.allclose(full[8:], prefix[8:])
    # a gap longer than max_gap_s restarts the filter: same answer as a fresh state
    p = F.FusionParams(max_gap_s=5.0)
    s = F.init(grid)
    for k in range(5):
        s, _ = F.update(s, jnp.asarray(lls[k]), float(k), 0.0, grid, p)
    _, after_gap = F.update(s, jnp.asarray(lls[5]), 100.0, 0.0, grid, p)
    _, fresh = F.update(F.init(grid), jnp.asarray(lls[5]), 100.0, 0.0, grid, p)
    np.testing.assert_allclose(np.asarray(after_gap), np.asarray(fresh), atol=1e-12)
    # separate tracks interleaved: each is filtered as if alone
    inter = F.run_tracks(np.concatenate([lls[:6], lls[:6]]), np.r_[t[:6], t[:6]], np.zeros(12), np.r_[[0] * 6, [1] * 6],
                         grid, p)
    np.testing.assert_allclose(inter[:6], inter[6:], atol=1e-12)


def test_motion_widens_the_prediction_and_float32_runs():
    grid = F.make_grid(600, dtype=jnp.float32)
    assert grid.dirs.dtype == jnp.float32
    ll = jnp.asarray(10.0 * np.asarray(grid.dirs) @ world_dir_from_bearing(0.0, 0.6), jnp.float32)
    s, _ = F.update(F.init(grid), ll, 0.0, 0.0, grid, F.FusionParams())
    still, _ = F.update(s, jnp.zeros_like(ll), 2.0, 0.0, grid, F.FusionParams())
    moving, _ = F.update(s, jnp.zeros_like(ll), 2.0, 15.0, grid, F.FusionParams())
    assert still.logp.dtype == jnp.float32
    assert float(jnp.max(moving.logp)) < float(jnp.max(still.logp)) < float(jnp.max(s.logp))


def test_online_update_from_body_estimates_with_quaternion():
    """The flight loop's path: body-frame (az, el) answers + attitude quaternion, one snapshot at a time."""
    rng = np.random.default_rng(4)
    grid = F.make_grid(1200)
    truth = world_dir_from_bearing(np.radians(120.0), np.radians(40.0))
    s = F.init(grid)
    errs = []
    for k in range(15):
        e = np.radians([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(0, 360)])
        r = rotation_from_euler(*e)
        u = _noisy(r.T @ truth, 1, 0.2, rng)[0]
        az, el = np.degrees(np.arctan2(-u[1], u[0])), np.degrees(np.arcsin(u[2]))
        s, est = F.update_estimate(s, az, el, _quat(r), float(k), 3.0, grid, kappa=5.0)
        errs.append(np.degrees(great_circle_rad(np.asarray(est), truth)))
    assert errs[-1] < 8.0 and int(s.n) == 15


def _far_pattern(rng, n=40):
    """What the estimator gives 60-80 m from a phone under canopy: 60 % around the truth's bearing (120 deg,
    25 deg spread) at a 42-deg depression, 40 % anywhere -- directions (n, 3) NED."""
    inlier = rng.uniform(size=n) < 0.6
    b = np.where(inlier, rng.normal(120, 25, n), rng.uniform(0, 360, n))
    d = np.where(inlier, rng.normal(42, 10, n), rng.uniform(20, 75, n))
    return world_dir_from_bearing(np.radians(b), np.radians(np.clip(d, 0, 89)))


def test_robust_fusion_keeps_scattered_far_estimates_off_straight_down():
    """A vMF product of scattered bearings concentrates on their vector mean (steep, wrong bearing); outlier-
    tolerant likelihoods and the mode's cap keep the bearing and the depression of the consistent majority."""
    grid = F.make_grid(400)
    p = F.FusionParams(max_gap_s=20.0)
    err = {True: [], False: []}
    dep = {True: [], False: []}
    for seed in range(6):
        obs = _far_pattern(np.random.default_rng(seed))
        for robust in (True, False):
            s = F.init(grid)
            for k, o in enumerate(obs):
                v = jnp.asarray(o)
                ll = F.robust_loglik(v, 12.0, grid, 0.2) if robust else F.estimate_loglik(v, 12.0, grid)
                s, mean = F.update(s, ll, k * 0.7, 2.0, grid, p)
            d, mass = F.mode_direction(s.logp, grid, np.radians(30.0)) if robust else (mean, 1.0)
            d = np.asarray(d)
            b = np.degrees(np.arctan2(d[1], d[0]))
            err[robust].append(abs((b - 120.0 + 180) % 360 - 180))
            dep[robust].append(np.degrees(np.arcsin(d[2])))
            assert 0.0 < float(mass) <= 1.0 + 1e-9
    assert np.median(err[True]) < 10.0 and np.median(err[True]) < 0.5 * np.median(err[False])
    assert abs(np.median(dep[True]) - 42.0) < 10.0  # the majority's depression
    assert np.median(dep[False]) > np.median(dep[True]) + 5.0  # the product is pulled toward straight down


def test_mode_cap_mass_is_one_when_concentrated_and_small_when_flat():
    grid = F.make_grid(400)
    truth = world_dir_from_bearing(np.radians(30.0), np.radians(50.0))
    peaked = F.estimate_loglik(jnp.asarray(truth), 200.0, grid)
    d, mass = F.mode_direction(peaked, grid, np.radians(30.0))
    assert float(mass) > 0.99 and np.degrees(great_circle_rad(np.asarray(d), truth)) < 3.0
    _, flat = F.mode_direction(jnp.zeros(grid.dirs.shape[0]), grid, np.radians(30.0))
    assert float(flat) < 0.2  # a 30-deg cap holds ~13 % of the hemisphere's directions


def test_window_stats_level_consistency_and_steepness():
    from wi2sar.mission.estimation import WorldEstimate, window_stats

    down = np.array([0.0, 0.0, 1.0])
    same = [WorldEstimate(k, 0.0, np.pi / 2, 1.0, down, k, rss) for k, rss in enumerate([-80.0, -70.0, -75.0])]
    level, r, steep = window_stats(same)
    assert level == -75.0 and r == pytest.approx(1.0) and steep == pytest.approx(np.pi / 2)
    # four 40-deg directions 90 deg apart in bearing: consistency sin(40), vector mean straight down
    ring = [WorldEstimate(k, 0.0, 0.0, 1.0, world_dir_from_bearing(np.radians(90.0 * k), np.radians(40.0)), k,
                          float("nan")) for k in range(4)]
    level, r, steep = window_stats(ring)
    assert np.isnan(level) and r == pytest.approx(np.sin(np.radians(40.0))) and steep == pytest.approx(np.pi / 2)


def _reference_tick(state, vs, kappas, t_s, speed_ms, grid, params, outlier, radius_rad):
    """The mission's fusion tick as it was written before ``robust_step``: one robust_loglik per estimate,
    summed, then update and mode_direction."""
    ll = 0.0
    for v, k in zip(vs, kappas, strict=True):
        ll = ll + F.robust_loglik(jnp.asarray(v, grid.dirs.dtype), k, grid, outlier)
    state, _ = F.update(state, ll, t_s, speed_ms, grid, params)
    d, mass = F.mode_direction(state.logp, grid, radius_rad)
    return state, np.asarray(d, float), float(mass)


@pytest.mark.parametrize("x64", [True, False])
def test_robust_step_matches_the_per_estimate_formulas(x64):
    """One jitted call per tick gives the old call-by-call answer: float64 to 1e-9 (posterior, direction, mass,
    time, count), float32 to its round-off; ticks of 1-12 estimates, a gap reset and time running backwards."""
    import jax

    from wi2sar.mission.estimation import _padded_rows

    rng = np.random.default_rng(7)
    obs = _far_pattern(rng, 120)
    sizes = rng.integers(1, 13, 24)
    times = np.cumsum(rng.uniform(0.1, 1.5, 24))
    times[10:] += 30.0  # a gap > max_gap_s: both reset
    times[16] = times[15] - 5.0  # backwards beyond clock jitter: both reset
    with jax.enable_x64(x64):
        dtype = jnp.float64 if x64 else jnp.float32
        grid = F.make_grid(400, dtype=dtype)
        p = F.FusionParams(max_gap_s=20.0, range_m=25.0)
        ref = new = F.init(grid)
        tol = 1e-9 if x64 else 1e-4
        row = 0
        for m, t in zip(sizes, times, strict=True):
            vs = obs[row:row + m] if row + m <= len(obs) else obs[:m]
            row += m
            kap = list(12.0 * rng.uniform(0.05, 1.0, m) ** 2)
            speed = float(rng.uniform(0, 4))
            ref, d_ref, mass_ref = _reference_tick(ref, vs, kap, float(t), speed, grid, p, 0.2, np.radians(30.0))
            dirs, kp = _padded_rows(list(vs), kap, np.dtype(dtype))
            out = F.robust_step(new, dirs, kp, int(m), float(t), speed, grid, p, np.radians(30.0), outlier=0.2)
            new, d_new, mass_new = F.unpack_step(np.asarray(out))
            assert np.max(np.abs(np.asarray(ref.logp, float) - new.logp)) < tol
            assert np.max(np.abs(d_ref - d_new)) < tol * 1e-2 and abs(mass_ref - mass_new) < tol * 1e-2
            assert float(ref.t_s) == float(new.t_s) and int(ref.n) == int(new.n)
        assert int(new.n) < len(sizes)  # the resets happened
