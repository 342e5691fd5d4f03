"""The mission's parts, each alone: the guide's explore -> guide -> stop machine against a recording vehicle,
estimation with the pose at each snapshot's own capture time, and a whole mission whose estimator answers random
directions (it must not report a confident position)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from wi2sar.flight.guidance import Belief


class _Link:
    def __init__(self):
        self.telemetry = SimpleNamespace(mode="AUTO", mission_seq=5, statustexts=[])
        self.modes: list[str] = []
        self.may_command = True

    def set_mode(self, mode: str) -> None:
        self.modes.append(mode)
        self.telemetry.mode = mode


class _Vehicle:
    """What MissionGuide commands, recorded."""

    def __init__(self):
        self.link = _Link()
        self.velocities: list[np.ndarray] = []
        self.resumed: list[int] = []
        self.reports: list[tuple] = []
        self.center = SimpleNamespace(from_ned=lambda n, e, d: (22.0 + n * 1e-5, 114.0 + e * 1e-5, 0.0))
        self.t = 0.0

    def survey_done(self, last: int, since: float) -> bool:
        return False

    def velocity(self, v, yaw=None) -> None:
        self.velocities.append(np.asarray(v, float))

    def resume_survey(self, seq: int) -> None:
        self.resumed.append(seq)
        self.link.telemetry.mode = "AUTO"

    def now(self) -> float:
        return self.t

    def report(self, lat, lon, radius_m, n, done) -> None:
        self.reports.append((lat, lon, radius_m))


class _Recorder:
    def __init__(self):
        self.events: list[tuple] = []
        self.decisions: list[dict] = []

    def event(self, name, t_s, /, **kw):
        self.events.append((name, t_s, kw))

    def decision(self, t_s, /, **kw):
        self.decisions.append({"t_s": t_s, **kw})


class _Beliefs:
    def __init__(self):
        self.b: dict[bytes, Belief] = {}
        self.forgotten: list[bytes] = []

    def forget(self, m):
        self.forgotten.append(m)
        self.b.pop(m, None)

    def belief(self, m):
        return self.b.get(m)

    def covariance(self, m):
        return np.eye(2)

    def misfit(self, m):
        b = self.b.get(m)
        return 1.0 if b is None or not math.isfinite(b.misfit) else b.misfit


def _guide(max_targets=1):
    from wi2sar.mission.guide import MissionGuide
    from wi2sar.mission.targets import Track
    from wi2sar.sim.scenario import Area, Drone, Meta, Radio, Scenario, Search

    sc = Scenario(Meta(), Area(), Radio(), Drone(alt_m=40.0),
                  Search(max_targets=max_targets, guided=True, guided_speed_ms=3.0, final_alt_m=25.0), (), ())
    veh, est, rec = _Vehicle(), _Beliefs(), _Recorder()
    mac = bytes.fromhex("020000000001")
    tracks = {mac: Track(mac, "net", 1.0, 1.0)}
    items = list(range(10))
    return MissionGuide(sc, veh, est, tracks, rec, items, first_wp_seq=2, ground_down_m=0.0, t0_auto_s=0.0), mac


def _report(pos):
    return SimpleNamespace(pos_ned=np.asarray(pos, float), vel_ned=np.zeros(3))


def test_guide_interrupts_the_survey_flies_to_the_belief_and_resumes_the_interrupted_item_when_lost():
    g, mac = _guide()
    assert g.decide(0.0, _report([0.0, 0.0, -40.0])) is None and g.phase == "explore"  # no belief: the survey
    g.est.b[mac] = Belief(1.0, math.radians(90.0), math.radians(30.0), 0.9, (0.0, 70.0), 25.0, 30)
    g.veh.link.telemetry.mission_seq = 6  # flying to item 6 when interrupted
    assert g.decide(1.0, _report([0.0, 0.0, -40.0])) is None
    assert g.phase == "guide" and g.veh.link.modes == ["GUIDED"] and g.resume_seq == 6
    v = g.veh.velocities[-1]
    assert v[1] > 2.9 and abs(v[0]) < 1e-6  # east, toward the trusted mean (radius 25 m < trust 40 m)
    t = 1.0
    while g.phase == "guide" and t < 200.0:  # the phone goes silent: hold, then lost
        t += 1.0
        g.decide(t, _report([0.0, 10.0, -40.0]))
    assert g.phase == "explore" and g.veh.resumed == [6]  # the item it was flying to, not the first waypoint
    lost = [e for e in g.rec.events if e[0] == "phase" and "lost" in e[2].get("why", "")]
    assert lost and "no packet" in lost[0][2]["why"]
    assert g.tracks[mac].located_s is None and g.tracks[mac].lost_until_s > t  # a pause before it is tried again


def test_guide_locates_only_after_circling_a_steady_mean_and_reports_its_radius():
    g, mac = _guide()
    mean = (30.0, 40.0)
    pos = np.array([0.0, 0.0, -40.0])
    g.est.b[mac] = Belief(0.5, math.atan2(40, 30), math.radians(35.0), 0.9, mean, 5.0, 200, misfit=1.0)
    end, t = None, 0.0
    while end is None and t < 300.0:
        t += 1.0
        rng = np.random.default_rng(int(t))
        jitter = rng.normal(0.0, 0.3, 2)  # a converged posterior: its mean moves by decimetres
        g.est.b[mac] = g.est.b[mac]._replace(t_s=t - 0.2, mean_ne=(mean[0] + jitter[0], mean[1] + jitter[1]))
        end = g.decide(t, _report(pos))
        if g.veh.velocities:
            pos = pos + g.veh.velocities[-1] * 1.0  # the vehicle does what it is told
    assert end == "1 target(s) located"
    tr = g.tracks[mac]
    assert math.dist(tr.located_ned[:2], mean) < 1.0 and tr.uncertainty_m == 5.0
    kinds = [d["kind"] for d in g.rec.decisions]
    reasons = [d["reason"] for d in g.rec.decisions if d["kind"] == "velocity"]
    assert kinds[-1] == "located" and any(r.startswith("orbit") for r in reasons)
    assert g.veh.reports and g.veh.reports[-1][2] == 5.0  # the GCS gets the radius
    located = [e for e in g.rec.events if e[0] == "located"]
    assert located and located[0][2]["radius90_m"] == 5.0 and located[0][2]["cov_ne_m2"] == [[1.0, 0.0], [0.0, 1.0]]


def test_guide_does_not_locate_a_mean_that_keeps_jumping():
    g, mac = _guide()
    pos = np.array([30.0, 40.0, -25.0])
    end, t = None, 0.0
    while end is None and t < 120.0:
        t += 1.0
        m = (30.0, 40.0) if int(t) % 4 < 2 else (45.0, 25.0)  # two modes, each a tight posterior
        g.est.b[mac] = Belief(t - 0.2, 0.0, math.radians(60.0), 0.9, m, 3.0, 300)
        end = g.decide(t, _report(pos))
        if g.veh.velocities:
            pos = pos + g.veh.velocities[-1] * 1.0
    assert g.tracks[mac].located_s is None


def test_guide_contradicted_by_its_packets_gives_up_and_starts_the_track_over():
    g, mac = _guide()
    g.params = g.params._replace(max_misfit=3.0)
    mean, pos = (30.0, 40.0), np.array([0.0, 0.0, -40.0])
    end, t = None, 0.0
    while g.phase != "explore" or t < 2.0:  # a tight, steady posterior whose packets point elsewhere
        t += 1.0
        g.est.b[mac] = Belief(t - 0.2, math.atan2(40, 30), math.radians(35.0), 0.9, mean, 2.0, 900, misfit=8.0)
        end = g.decide(t, _report(pos))
        pos = pos + g.veh.velocities[-1] * 1.0 if g.veh.velocities else pos
        assert end is None and t < 400.0
    assert g.tracks[mac].located_s is None and not g.veh.reports  # never reported
    assert any(d["reason"].startswith("orbit") and "contradict" in d["reason"] for d in g.rec.decisions)
    assert g.est.forgotten == [mac]  # its posterior is dropped: the next approach starts from fresh packets
    restart = [e for e in g.rec.events if e[0] == "restart"]
    assert len(restart) == 1 and "misfit 8.00 > 3" in restart[0][2]["what"]
    lost = [e for e in g.rec.events if e[0] == "phase" and "lost" in e[2].get("why", "")]
    # given up after MAX_ORBIT_LAPS laps of the orbit (each ~38 s at 2 m/s on 12 m), long before MAX_GUIDE_S
    laps = g.params.max_orbit_laps
    assert lost and f"circled the mean {laps:.1f} times, not located" in lost[0][2]["why"], lost
    assert lost[0][1] < 60.0 + laps * 2 * math.pi * 12.0 / 2.0, lost


def test_estimation_turns_each_snapshot_with_the_pose_at_its_own_capture_time(root):
    from wi2sar.array import load_layout
    from wi2sar.doa import DirectionFinder
    from wi2sar.frames import rotation_from_euler
    from wi2sar.mission.estimation import Estimation
    from wi2sar.template.format import load_template

    layout = load_layout(root / "lenses/layouts/paper-2024.json")
    df = DirectionFinder(load_template(root / "templates/wifi-5g-15cm-measured.npz"), layout)
    est = Estimation(df, 0.0)
    poses = {1.0: np.asarray(rotation_from_euler(0.0, 0.0, 0.0)), 1.1: np.asarray(rotation_from_euler(0.0, 0.0, 1.5))}
    asked: list[float] = []

    def pose_at(t):
        asked.append(t)
        return poses[round(t, 1)], np.array([0.0, 0.0, -30.0])

    rss = np.linspace(-60.0, -80.0, layout.n)
    snaps = [SimpleNamespace(t_s=1.1, ta=b"x" * 6, rss_dbm=rss), SimpleNamespace(t_s=1.0, ta=b"x" * 6, rss_dbm=rss)]
    ev = est.update(snaps, pose_at)
    assert sorted(asked) == [1.0, 1.1] and [e.t_s for e in ev] == [1.0, 1.1]  # estimated in capture order
    np.testing.assert_allclose(ev[0].rotation, poses[1.0])
    np.testing.assert_allclose(ev[1].rotation, poses[1.1])
    # the same readings under a yaw of 1.5 rad: the world direction turns by 1.5 rad about the vertical
    b0, b1 = (math.atan2(e.u_world[1], e.u_world[0]) for e in ev)
    assert (b1 - b0) % (2 * math.pi) == pytest.approx(1.5, abs=1e-4)
    assert est.belief(b"x" * 6).packets == 2 and est.belief(b"x" * 6).t_s == 1.1


def test_a_nic_that_listened_but_did_not_decode_is_evidence(root):
    """Frames one NIC decoded and the others, listening, did not: those antennas are censored at the sensitivity,
    exactly as the artifact flights log such frames (their floor, -92 dBm) and the flight-log replay reads them; a
    NIC reported silent is missing, not censored."""
    from wi2sar.array import load_layout
    from wi2sar.doa import DirectionFinder
    from wi2sar.frames import great_circle_rad, world_dir_from_bearing
    from wi2sar.mission.estimation import Estimation
    from wi2sar.runtime import nicmap
    from wi2sar.sim import channel as ch
    from wi2sar.sim.scenario import Radio
    from wi2sar.template.format import load_template

    layout = load_layout(root / "lenses/layouts/paper-2024.json")
    tpl = load_template(root / "templates/wifi-5g-15cm-measured.npz")
    df = DirectionFinder(tpl, layout)
    r = Radio()  # the world's lens: the template plus the default beam error the estimator does not know
    beam = ch.Beam(layout.look_dirs(), tpl, offsets_db=df.noise.bias_for(layout.tags), error_db=r.beam_error_db,
                   error_corr_deg=r.beam_error_corr_deg, error_seed=1)
    chains = nicmap.from_layout(layout).antenna_positions(layout)
    rng = np.random.default_rng(5)
    floor = -92.0
    snaps, truth = [], []
    while len(snaps) < 60:  # shallow, weak frames that only one NIC decodes
        v = world_dir_from_bearing(rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(20.0, 45.0)))
        rss = -75.0 + beam.gains_db(v[None])[0] + rng.normal(0.0, 1.5, layout.n)
        decoded = [nic for nic, c in chains.items() if max(rss[list(c.values())]) > floor + 0.5]
        if len(decoded) != 1:
            continue
        keep = np.zeros(layout.n, bool)
        keep[list(chains[decoded[0]].values())] = True
        snaps.append(SimpleNamespace(t_s=float(len(snaps)), ta=bytes([len(snaps)]) * 6,
                                     rss_dbm=np.where(keep, np.round(rss), np.nan)))
        truth.append(v)
    def level(t):
        return np.eye(3), np.array([0.0, 0.0, -30.0])

    def errors(est, listening=None):
        ev = est.update(snaps, level, listening)
        return ev, np.degrees(great_circle_rad(np.array([e.u_world for e in ev]), np.array(truth)))

    ev_c, err_c = errors(Estimation(df, 0.0, floor_dbm=floor))
    assert all(1 <= e.heard <= 2 and (e.censored == np.isnan(e.rss_dbm)).all() for e in ev_c)
    logged = np.array([np.where(np.isnan(s.rss_dbm), floor, s.rss_dbm) for s in snaps])  # as the flight logs hold it
    e_log, _ = df.estimate_batch(logged, np.broadcast_to(np.eye(3), (len(snaps), 3, 3)), np.full(len(snaps), floor))
    np.testing.assert_allclose(np.array([e.u_world for e in ev_c]), np.asarray(e_log.u_world), atol=1e-6)
    assert np.median(err_c) < 25.0  # one NIC's two chains and eight "below the floor" still point the way
    silent = np.ones(layout.n, bool)
    silent[list(chains[next(iter(chains))].values())] = False  # that NIC is reported silent
    ev_s, _ = errors(Estimation(df, 0.0, floor_dbm=floor), silent)
    assert all(not (e.censored & ~silent).any() for e in ev_s)
    # each snapshot with the NICs that were listening when it was taken (the loop estimates a decision's worth
    # of them at once): the first half before that NIC fell silent, the second half after
    half = len(snaps) // 2
    paired = [(s, np.ones(layout.n, bool) if k < half else silent) for k, s in enumerate(snaps)]
    ev_p = Estimation(df, 0.0, floor_dbm=floor).update(paired, level)
    for e in ev_p:
        k = int(e.target[0])
        np.testing.assert_array_equal(e.censored, (ev_c if k < half else ev_s)[k].censored)
    assert any(e.censored[~silent].any() for e in ev_p[:half]) and not any(e.censored[~silent].any()
                                                                          for e in ev_p[half:])


def test_a_random_direction_estimator_does_not_report_a_confident_position(tmp_path, root, monkeypatch):
    """The estimator replaced by random directions (each packet a sharp likelihood around a random direction):
    the mission must report a radius much larger than with the real estimator, or not locate at all."""
    import jax.numpy as jnp

    from wi2sar.doa import estimator as est_mod
    from wi2sar.doa import finder as finder_mod
    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    real = finder_mod.DirectionFinder.estimate_batch
    rng = np.random.default_rng(0)

    def random_batch(self, rss_dbm, rotation=None, floor_dbm=None):
        e, pk = real(self, rss_dbm, rotation, floor_dbm)
        b = np.asarray(pk.ll).shape[0]
        r = rng.normal(size=(b, 3))
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        r[:, 2] = np.abs(r[:, 2])  # below the drone, as a phone on the ground would be
        rot = np.broadcast_to(np.eye(3), (b, 3, 3)) if rotation is None else np.asarray(rotation, float)
        dirs = np.asarray(self.table.dirs, float)
        ll = 30.0 * (r @ dirs.T - 1.0)  # a sharp (~10 deg) likelihood around a random direction
        u = jnp.asarray(np.einsum("bij,bj->bi", rot.reshape(b, 3, 3), r))
        return est_mod.Estimate(jnp.asarray(r), u, e.quality, e.n_heard), est_mod.Packet(
            jnp.asarray(ll, pk.ll.dtype), pk.n_heard)

    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    monkeypatch.setattr(finder_mod.DirectionFinder, "estimate_batch", random_batch)
    res = run_mission(sc, tmp_path / "rand", seed=0, progress=False, write_pictures=False)
    (t,) = res["targets"]
    assert t["proven"]
    if t["located_s"] is not None:  # located anyway: the truth must lie inside the reported circle
        assert t["radius90_m"] >= t["error_m"], t
        assert t["radius90_m"] > 15.0, t
    out = [json.loads(x) for x in (tmp_path / "rand" / "mission.jsonl").read_text().splitlines()]
    assert out[-1]["event"] == "end"


def test_the_snapshots_after_the_last_decision_are_logged_too(tmp_path, root):
    """Estimation runs at the decisions' cadence, which is ``decide_s`` to the tick (not one tick late whenever the
    sum of the ticks falls short of it); a mission that ends between two decisions still estimates and logs the
    snapshots selected since the last one (nothing captured is lost)."""
    import dataclasses

    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    sc = dataclasses.replace(sc, meta=dataclasses.replace(sc.meta, duration_s=41.5))
    res = run_mission(sc, tmp_path / "m", seed=0, progress=False, write_pictures=False, decide_s=3.0)
    assert res["end"] == "duration" and res["targets"][0]["proven"]
    snaps = [json.loads(x) for x in (tmp_path / "m" / "snapshots.jsonl").read_text().splitlines()]
    decs = [json.loads(x) for x in (tmp_path / "m" / "decisions.jsonl").read_text().splitlines()]
    times = sorted({d["t_s"] for d in decs})
    assert len(times) >= 10 and np.allclose(np.diff(times), 3.0, atol=1e-6), np.diff(times)
    last = times[-1]
    after = [s for s in snaps if s["fused_t_s"] > last + 1e-6]
    assert after and all(last - 1.0 < s["t_exact"] <= res["sim_seconds"] for s in after)


def test_the_world_in_a_process_of_its_own_flies_the_same_mission_bit_for_bit(tmp_path, root):
    """With the radio world stepped in its own process, overlapping the vehicle's ticks (wi2sar.sim.world_process),
    the mission is the one flown with the world in this process: every log line (wall-clock stamps aside), every
    NIC's capture file and the targets."""
    import re

    from wi2sar.mission.loop import run_mission
    from wi2sar.sim import world_process
    from wi2sar.sim.scenario import load_scenario

    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    here = run_mission(sc, tmp_path / "here", seed=2, progress=False, write_pictures=False, world_process=False)
    world_process._end_idle()  # a new child (an earlier test's may have tabulated a beam with JAX: a cold cache)
    apart = run_mission(sc, tmp_path / "apart", seed=2, progress=False, write_pictures=False, world_process=True)
    child = world_process._IDLE[-1][0].pid  # kept for the next mission
    maps = Path(f"/proc/{child}/maps")
    if maps.exists():  # (Linux) the world's process, its beam tables cached (by the run here), did not load JAX
        assert "jaxlib" not in maps.read_text() and "numpy" in maps.read_text()
    again = run_mission(sc, tmp_path / "again", seed=2, progress=False, write_pictures=False, world_process=True)
    assert world_process._IDLE[-1][0].pid == child  # the same child flew the second world
    assert (here["world_process"], apart["world_process"]) == (False, True)

    def lines(path):
        return [re.sub(r'"wall_s":[0-9.e-]+,?|tcp:127\.0\.0\.1:[0-9]+', "", x) for x in path.read_text().splitlines()]

    assert here["targets"][0]["proven"]
    nics = sorted(p.name for p in (tmp_path / "here" / "nic").iterdir())
    assert len(nics) >= 6
    for run, res in (("apart", apart), ("again", again)):
        assert here["targets"] == res["targets"]
        assert here["counters"] == res["counters"] and here["flight"] == res["flight"]
        for name in ("mission.jsonl", "decisions.jsonl", "snapshots.jsonl", "telemetry.jsonl"):
            assert lines(tmp_path / "here" / name) == lines(tmp_path / run / name), (run, name)
        assert nics == sorted(p.name for p in (tmp_path / run / "nic").iterdir())
        for name in nics:
            assert (tmp_path / "here" / "nic" / name).read_bytes() == (tmp_path / run / "nic" / name).read_bytes()


def test_a_world_that_fails_in_its_process_is_an_error_here_and_the_process_ends(root):
    from wi2sar.array import load_layout
    from wi2sar.sim.scenario import load_scenario
    from wi2sar.sim.world import Pose
    from wi2sar.sim.world_process import WorldProcess

    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    layout = load_layout(sc.resolve(sc.drone.layout))
    wp = WorldProcess(sc, layout, 0, template="not a template")  # the child's RadioWorld cannot read it
    assert len(wp.nic_ids) == len(wp.bssids) >= 2  # the layout's NICs, known before the world is built
    with pytest.raises(RuntimeError, match="radio world process: .*Error"):
        wp.step(0.0, 0.2, Pose(np.zeros(3), np.eye(3)))
    wp.close()
    assert wp._proc.poll() is not None
    with pytest.raises(RuntimeError, match="AttributeError"):  # again, at once: not waiting on a broken child
        _ = wp.stations


def test_steps_begun_ahead_come_back_in_order_and_the_child_records_the_same_nic_files(root, tmp_path):
    """Several world steps begun before any is read (the vehicle flying ahead) answer in order, each the step the
    world computes in this process; the child's per-NIC files are the ones a recorder here writes."""
    from wi2sar.array import load_layout
    from wi2sar.runtime.records import NicRecorder
    from wi2sar.sim.scenario import load_scenario
    from wi2sar.sim.world import Pose, RadioWorld
    from wi2sar.sim.world_process import WorldProcess

    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    layout = load_layout(sc.resolve(sc.drone.layout))
    here, apart = RadioWorld(sc, layout, 4), WorldProcess(sc, layout, 4)
    files = apart.nic_recorder(tmp_path / "apart")
    mine = NicRecorder.for_source(tmp_path / "here", here)
    victim = next(st for st in here.stations if st.victim).pos_ned  # flown past, 30 m up
    steps = [(0.2 * k, 0.2 * (k + 1), Pose(np.asarray(victim, float) + [30.0 - 1.5 * k, 5.0, -30.0], np.eye(3)))
             for k in range(40)]
    got = []
    try:
        for k in range(0, len(steps), 5):  # five begun, then five read
            for t0, t1, pose in steps[k:k + 5]:
                apart.step_begin(t0, t1, pose)
            got += [apart.step_end() for _ in range(5)]
        with pytest.raises(RuntimeError, match="no step begun"):
            apart.step_end()
        files.close(apart.stations)
    finally:
        apart.close()
    want = []
    for t0, t1, pose in steps:
        caps = [tuple(c) for c in here.step(t0, t1, pose)]
        mine.write(caps, t0)
        want.append(caps)
    mine.close(here.stations)
    assert got == want and sum(map(len, want)) > 0
    names = sorted(p.name for p in (tmp_path / "here").iterdir())
    assert "truth.jsonl" in names and names == sorted(p.name for p in (tmp_path / "apart").iterdir())
    for name in names:
        assert (tmp_path / "here" / name).read_bytes() == (tmp_path / "apart" / name).read_bytes(), name


def test_beacons_made_ahead_are_the_frames_the_steps_make(root):
    """The world's process makes the next beacons while it waits (RadioWorld.prepare): the same captures, with a
    NIC silent for a while and a jump back in time (a step that starts over)."""
    import dataclasses

    from wi2sar.array import load_layout
    from wi2sar.runtime.radiotap import parse_frame
    from wi2sar.sim.scenario import Fault, load_scenario
    from wi2sar.sim.world import Pose, RadioWorld

    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    sc = dataclasses.replace(sc, faults=(*sc.faults, Fault("nic-silent", 1.0, 1.5)))
    layout = load_layout(sc.resolve(sc.drone.layout))
    plain, ahead = RadioWorld(sc, layout, 5), RadioWorld(sc, layout, 5)
    victim = next(st for st in plain.stations if st.victim).pos_ned
    windows = [(0.2 * k, 0.2 * (k + 1)) for k in range(30)] + [(2.0, 2.2), (2.2, 2.4)]
    got, want = [], []
    for k, (t0, t1) in enumerate(windows):
        pose = Pose(np.asarray(victim, float) + [20.0 - k, 0.0, -30.0], np.eye(3))
        if k % 3:
            ahead.prepare()
        got.append([tuple(c) for c in ahead.step(t0, t1, pose)])
        want.append([tuple(c) for c in plain.step(t0, t1, pose)])
    assert got == want
    frames = [(c[0], c[1], parse_frame(c[2])) for caps in want for c in caps]
    beacons = [(nic, t) for nic, t, f in frames if (f.type, f.subtype) == (0, 8)]
    assert len({nic for nic, _ in beacons}) == len(plain.nic_ids)  # every NIC's own beacons, made ahead or not
    silent = plain.nic_ids[0]
    assert not [t for nic, t in beacons if nic == silent and 1.0 <= t < 2.5]  # none while the first NIC is silent


def test_a_prestarted_world_process_is_the_one_the_next_world_uses(root):
    """``wi2sar mission`` starts the world's process before its imports (prestart); the next world is built in it,
    and knows its number of stations before it is built."""
    from wi2sar.array import load_layout
    from wi2sar.sim import world_process
    from wi2sar.sim.scenario import load_scenario
    from wi2sar.sim.world import Pose

    if not world_process.available():
        pytest.skip("one CPU: no world process")
    sc = load_scenario(root / "design" / "scenarios" / "paper-large-area.toml")
    world_process.prestart()
    child = world_process._IDLE[-1][0]
    wp = world_process.WorldProcess(sc, load_layout(sc.resolve(sc.drone.layout)), 3)
    try:
        assert wp._proc is child and wp.n_stations == len(wp.stations) > len(sc.victims)
        assert isinstance(wp.step(0.0, 0.2, Pose(np.array([0.0, 0.0, -30.0]), np.eye(3))), list)
    finally:
        wp.close()


def test_the_world_process_tells_a_waiting_request_from_none_without_blocking():
    import os
    import pickle

    from wi2sar.sim.world_process import _Requests, _write_request

    r, w = os.pipe()
    try:
        reqs = _Requests(r)
        assert not reqs.waiting()  # nothing sent: the child records its NIC files meanwhile
        with os.fdopen(os.dup(w), "wb") as f:
            _write_request(f, ("step", 0.0, 0.2))
            _write_request(f, ("state",))
        assert reqs.waiting()
        assert reqs.next() == ("step", 0.0, 0.2)
        assert reqs.waiting()  # the second came in the same read: buffered here, not in the pipe
        assert reqs.next() == ("state",)
        assert not reqs.waiting()
        data = pickle.dumps(("nic", "/x"))
        os.write(w, len(data).to_bytes(4, "little") + data[:3])  # a request on its way: waiting, read when whole
        assert reqs.waiting()
        os.write(w, data[3:])
        assert reqs.next() == ("nic", "/x")
        os.close(w)
        w = None
        with pytest.raises(EOFError):
            reqs.next()
    finally:
        os.close(r)
        if w is not None:
            os.close(w)
