"""The built-in vehicle reports truth + Gauss-Markov GPS/attitude errors and flies in wind (issue 15); the
scenario defaults are vehicle_fit's numbers on the artifact trial."""

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from vehicle_double import VehicleDouble, airborne

from wi2sar.errors import UserError
from wi2sar.flight.geodesy import LocalFrame
from wi2sar.frames import rotation_from_euler
from wi2sar.mission.vehicles import sim_vehicle_params
from wi2sar.sim.mavlink_server import VehicleServer
from wi2sar.sim.scenario import Drone, parse_scenario
from wi2sar.sim.vehicle import SimVehicle, VehicleParams

HOME = (47.3977, 8.5456, 488.0)


def _errors(params: VehicleParams, duration_s: float, dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(GPS error (N, 3) m, attitude error (N, 3) rad) reported - true, every dt_s, on the ground (the error
    processes do not depend on the flight)."""
    v = SimVehicle(*HOME, params)
    gps, att = [], []
    for _ in range(int(duration_s / dt_s)):
        v.step(dt_s)
        gps.append(v.reported_pos() - v.pos)
        r, p, y = v.reported_euler()
        tr, tp, ty = v.euler()
        att.append([r - tr, p - tp, (y - ty + math.pi) % (2 * math.pi) - math.pi])
    return np.array(gps), np.array(att)


def _autocorr(x: np.ndarray, lag: int) -> float:
    return float(np.mean(x[lag:] * x[:-lag]) / np.mean(x**2))


def test_reported_errors_have_the_configured_std_and_correlation_time():
    tau_gps, tau_att, dt = 5.0, 0.5, 0.1
    p = VehicleParams(gps_error_m=2.0, gps_error_vertical_m=0.5, gps_error_tau_s=tau_gps,
                      attitude_error_rad=math.radians(1.0), yaw_error_rad=math.radians(3.0),
                      attitude_error_tau_s=tau_att, seed=11)
    gps, att = _errors(p, 2000.0, dt)
    # a Gauss-Markov sample of length T has about T / (2 tau) independent values: 4-sigma tolerance on the std
    for errs, tau, sd in ((gps, tau_gps, [2.0, 2.0, 0.5]), (att, tau_att, np.radians([1.0, 1.0, 3.0]))):
        n_eff = 2000.0 / (2 * tau)
        rel = 4 / math.sqrt(2 * n_eff)
        np.testing.assert_allclose(errs.std(axis=0), sd, rtol=rel)
        assert np.all(np.abs(errs.mean(axis=0)) < 4 * np.asarray(sd) / math.sqrt(n_eff))
        lag = int(round(tau / dt))
        for k in range(3):  # correlation e^-1 at one time constant; nearly none at five
            assert _autocorr(errs[:, k], lag) == pytest.approx(math.exp(-1), abs=4 / math.sqrt(n_eff))
            assert abs(_autocorr(errs[:, k], 5 * lag)) < 4 / math.sqrt(n_eff)
    assert abs(np.corrcoef(gps[:, 0], att[:, 0])[0, 1]) < 0.1  # independent processes


def test_every_message_carries_the_same_error_and_the_truth_stays_true():
    v = SimVehicle(*HOME, VehicleParams(gps_error_m=3.0, attitude_error_rad=math.radians(2.0),
                                        yaw_error_rad=math.radians(5.0), seed=2))
    srv = VehicleServer(v, "tcp:127.0.0.1:0", speedup=None)
    try:
        srv.advance(30.0)
        frame = LocalFrame(*HOME)
        g, loc = srv._message(33), srv._message(32)
        ned_g = np.asarray(frame.to_ned(g.lat / 1e7, g.lon / 1e7, g.alt / 1000.0), float)
        ned_l = np.array([loc.x, loc.y, loc.z])
        np.testing.assert_allclose(ned_g, ned_l, atol=0.02)  # one error process (1e-7 deg / mm quantization)
        assert g.relative_alt / 1000.0 == pytest.approx(-loc.z, abs=1e-3)
        assert np.linalg.norm(ned_l - v.pos) > 0.1  # reported != truth ...
        np.testing.assert_allclose(v.truth().pos_ned_m, v.pos)  # ... and the truth (the radio world's) is true
        a, q = srv._message(30), srv._message(31)
        R_e = rotation_from_euler(a.roll, a.pitch, a.yaw)
        w, x, y, z = q.q1, q.q2, q.q3, q.q4
        R_q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R_e, R_q, atol=1e-5)  # ATTITUDE and ATTITUDE_QUATERNION agree
        assert np.degrees(np.arccos(np.clip((np.trace(R_e.T @ v.R) - 1) / 2, -1, 1))) > 0.1
        assert g.hdg / 100.0 == pytest.approx(math.degrees(a.yaw) % 360, abs=0.02)
    finally:
        srv.close()


def test_zero_keys_report_the_exact_truth():
    d = dataclasses.replace(Drone(), gps_noise_m=0.0, gps_noise_vertical_m=0.0, attitude_noise_deg=0.0,
                            yaw_noise_deg=0.0)
    sc = _scenario({})
    p = sim_vehicle_params(dataclasses.replace(sc, drone=d), seed=5)
    gps, att = _errors(p, 20.0)
    assert not gps.any() and not att.any()
    v = SimVehicle(*HOME, p)
    v.step(0.1)
    assert v.reported_lla() == v.lla() and np.array_equal(v.reported_quaternion(), v.quaternion())


def test_same_scenario_and_seed_same_errors_other_seed_other_errors():
    sc = _scenario({})
    a, b, c = (_errors(sim_vehicle_params(sc, s), 10.0)[0] for s in (3, 3, 4))
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_wind_from_the_scenario_tilts_the_vehicle_into_it_and_it_still_reaches_the_waypoint():
    sc = _scenario({"wind_ms": 8.0, "wind_from_deg": 90.0, "gps_noise_m": 0.0, "gps_noise_vertical_m": 0.0,
                    "attitude_noise_deg": 0.0, "yaw_noise_deg": 0.0})
    p = sim_vehicle_params(sc, 1)
    np.testing.assert_allclose(p.wind_ned_ms, (0.0, -8.0, 0.0), atol=1e-9)  # from the east: blows west
    d = VehicleDouble(**{f.name: getattr(p, f.name) for f in dataclasses.fields(p)
                         if f.name not in ("gps_fix_after_s", "ready_after_s")})
    try:
        link = airborne(d)
        # while the controller learns the wind it drifts downwind (west), then holds
        assert d.vehicle.pos[1] < -0.05
        d.advance(link, 6.0)
        tr = d.vehicle.truth()
        assert np.linalg.norm(tr.vel_ned_ms) < 0.1
        up = -np.asarray(d.vehicle.R)[:, 2]  # thrust direction, NED
        east_lean_deg = math.degrees(math.atan2(up[1], -up[2]))
        assert east_lean_deg == pytest.approx(math.degrees(math.atan(p.drag_per_m * 64.0 / 9.80665)), abs=0.5)
        target = np.array([30.0, 20.0, -10.0])
        assert d.vehicle.set_guided_position(target)
        d.advance(link, 40.0)
        assert np.linalg.norm(d.vehicle.pos - target) < 0.5  # the ground track still gets there
    finally:
        d.close()


def test_gusts_push_the_vehicle_about_its_hold():
    calm, gusty = (SimVehicle(*HOME, VehicleParams(gps_fix_after_s=0.0, ready_after_s=0.0, gust_ms=g, seed=4))
                   for g in (0.0, 2.0))
    spread = []
    for v in (calm, gusty):
        v.home_set = True
        v.set_mode("GUIDED")
        v.arm(force=True)
        v.takeoff(10.0)
        xs = []
        for i in range(3000):
            v.step(0.04)
            if i > 500:
                xs.append(v.pos[:2].copy())
        spread.append(float(np.std(np.array(xs), axis=0).max()))
    assert spread[0] < 1e-3 < 0.02 < spread[1]


@pytest.mark.parametrize("key,value", [("gps_noise_m", -0.1), ("gps_corr_s", 0.0), ("attitude_noise_deg", 45.0),
                                       ("wind_ms", 50.0), ("wind_from_deg", 360.0), ("gust_ms", "strong"),
                                       ("attitude_corr_s", -1.0), ("yaw_noise_deg", -1.0)])
def test_bad_keys_are_one_line_errors_naming_the_key(key, value):
    with pytest.raises(UserError) as e:
        _scenario({key: value})
    assert f"[drone] {key}" in str(e.value) and "\n" not in str(e.value)


def test_defaults_are_the_fit_to_the_artifact_trial(ae):
    from wi2sar.sim.vehicle_fit import TRIAL_CSV, fit_vehicle

    fit = fit_vehicle(ae / TRIAL_CSV)
    d = Drone()
    digits = {"gps_noise_m": 2, "gps_noise_vertical_m": 2, "gps_corr_s": 1, "attitude_noise_deg": 2,
              "yaw_noise_deg": 2, "attitude_corr_s": 1, "wind_ms": 1, "wind_from_deg": 0}
    for key, n in digits.items():
        assert getattr(d, key) == pytest.approx(round(getattr(fit, key), n), abs=1e-9), key
    assert 0.5 < fit.gps_corr_s < 20 and 0 < fit.wind_ms < 15  # the fits found something physical
    # the lens's mount error: the trial's body-fixed level bias (rms of its two axes), rounded to a degree
    assert d.mount_error_deg == pytest.approx(round(float(np.sqrt(np.mean(np.square(fit.level_bias_deg))))), abs=1e-9)


def test_the_world_flies_the_lens_as_built_not_as_configured():
    """The world's lens sits off the configured mount by a seeded rotation of the configured std; zero is exact,
    and a 90-degree configured yaw turns which antenna hears a transmitter ahead."""
    from wi2sar.array.layout import load_layout
    from wi2sar.sim.world import Pose, RadioWorld

    exact = Drone(mount_rotation_deg=(0.0, 0.0, 90.0), mount_error_deg=0.0)
    np.testing.assert_allclose(exact.built_mount_rotation(3), exact.mount_rotation(), atol=1e-12)
    d = Drone(mount_error_deg=2.0)
    ang = [math.degrees(math.acos(np.clip((np.trace(d.built_mount_rotation(s)) - 1) / 2, -1, 1))) for s in range(400)]
    # the angle of a rotation with three N(0, s^2) small Euler angles is ~ s chi_3: mean s sqrt(8 / pi)
    assert np.mean(ang) == pytest.approx(2.0 * math.sqrt(8 / math.pi), rel=0.08)
    assert not np.allclose(d.built_mount_rotation(1), d.built_mount_rotation(2))
    sc = _scenario({})
    lay = load_layout(sc.resolve(sc.drone.layout))
    best = []
    for yaw in (0.0, 90.0):
        sc2 = dataclasses.replace(sc, drone=dataclasses.replace(sc.drone, mount_rotation_deg=(0.0, 0.0, yaw),
                                                                mount_error_deg=0.0))
        w = RadioWorld(sc2, lay, seed=0)
        np.testing.assert_allclose(w.mount, sc2.drone.mount_rotation(), atol=1e-12)
        w.pose = Pose(np.zeros(3) + w._pos_ned[0] - np.array([60.0, 0.0, 30.0]), np.eye(3))  # the station ahead
        w._link = None
        base, _, _ = w._links()
        best.append(int(np.argmax(base[0])))
    looks = lay.look_dirs()
    d0 = np.array([60.0, 0.0, 30.0]) / np.linalg.norm([60.0, 0.0, 30.0])  # body direction to the station
    rz = Drone(mount_rotation_deg=(0.0, 0.0, 90.0)).mount_rotation()
    assert best[0] == int(np.argmax(looks @ d0))  # the antenna facing it
    assert best[1] == int(np.argmax(looks @ (rz.T @ d0)))  # the antenna facing it once the lens is turned
    assert best[0] != best[1]


def _scenario(drone: dict):
    data = tomllib.loads((Path(__file__).resolve().parents[1] / "design/scenarios/paper-forest-trial.toml").read_text())
    data.setdefault("drone", {}).update(drone)
    return parse_scenario(data, "s.toml")
