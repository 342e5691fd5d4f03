"""The end-to-end mission: radio world -> frame bytes on N NICs -> runtime parser / handshake verifier / target
registry / snapshot aggregator -> estimator -> world-frame fusion -> decisions -> vehicle over MAVLink.

The flight stage flies it: exploration is ``wi2sar.flight.planner.survey_plan`` uploaded as a MAVLink mission and
flown in AUTO (as ``wi2sar fly survey``); a proven target with a fused estimate enters a ``TargetQueue`` and
interrupts the survey (GUIDED), ``wi2sar.flight.guidance.guidance_step`` turns the fused world-frame estimates
into velocity setpoints and the stop decision, ``link.report_target`` tells the GCS (STATUSTEXT + marker), then
the next queued target or the survey resumes (``set_current_item`` + AUTO). ``radio=`` swaps the simulated
radio world for real captures (``wi2sar.mission.live``).

One virtual clock (the vehicle's): every ``tick_s`` the radio world runs with the vehicle's *true* pose, the
captures go through the same runtime code as live monitor sockets, and once per ``decide_s`` the mission
decides from what the autopilot *reported*. Nothing in the decision path reads simulation truth; truth is
only used afterwards to score (error_m, discovery latency).

Logs (append-only, in ``out_dir``): ``mission.jsonl`` (events, faults, counters), ``snapshots.jsonl`` (every
snapshot of a proven target with the reported pose), ``decisions.jsonl`` (every decision's inputs and
command; ``wi2sar mission --replay DIR`` re-runs them), ``frames-*.pcapng`` (every frame of a target and the
handshakes, through the runtime's pcapng ring), ``telemetry.jsonl`` (the link's log).
"""

from __future__ import annotations

import gc
import math
import os
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wi2sar.errors import UserError
from wi2sar.sim.scenario import Scenario

NLOS_EXCESS_DB = 15.75  # the artifact's NLoS working ranges (fitted, wi2sar.sim.channel_fit.fit_air)


@dataclass
class Track:
    """What the mission knows about one proven target (plus truth for scoring, filled afterwards)."""

    mac: bytes
    ssid: str
    proven_s: float
    first_heard_s: float
    snapshots: int = 0
    located_s: float | None = None
    located_ned: tuple | None = None
    uncertainty_m: float | None = None
    lost_until_s: float = -math.inf
    last_heard_s: float = -math.inf
    last_est_s: float = -math.inf
    quiet: bool = False
    estimates: list = field(default_factory=list)  # (t, pos_n, pos_e, bearing, el, quality) of decisions


class JsonLog:
    """Append-only JSON lines (O_APPEND); ``flush_s``: see :class:`wi2sar.runtime.records.LineWriter`."""

    def __init__(self, path: Path, flush_s: float = 0.0):
        from wi2sar.runtime.records import SnapshotLog

        self._log = SnapshotLog(path, flush_s)

    def write(self, event: str, t_s: float, **kw) -> None:
        self._log.append({"event": event, "t_s": round(float(t_s), 4), **kw})

    def flush(self) -> None:
        self._log.flush()

    def close(self) -> None:
        self._log.close()


class _Timer:
    """Wall seconds per section (``s``) and CPU seconds of the loop's thread per section (``cpu``: on a shared
    machine the wall split depends on the load, the CPU split much less). The thread's clock, not the
    process's: reading the process CPU clock sums over every thread (XLA's pool included) and cost up to
    ~60 us a read while those threads were busy -- 12 % of the loop at six reads a tick."""

    def __init__(self):
        self.s = defaultdict(float)
        self.cpu = defaultdict(float)
        self._c = time.thread_time()

    def add(self, key: str, t0: float) -> float:
        t, c = time.perf_counter(), time.thread_time()
        self.s[key] += t - t0
        self.cpu[key] += c - self._c
        self._c = c
        return t

    def mark(self) -> float:
        """Start a section here (wall and CPU)."""
        self._c = time.thread_time()
        return time.perf_counter()


def enable_compile_cache() -> str | None:
    """JAX's persistent compilation cache, so a mission's startup does not recompile the estimator, fusion and
    beam programs every run: ``WI2SAR_JAX_CACHE``, default ``$WI2SAR_CACHE/jax`` (``~/.cache/wi2sar/jax``);
    ``off`` disables. Left alone when the caller configured one. Returns the directory in use."""
    import jax

    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    base = os.environ.get("WI2SAR_CACHE", str(Path.home() / ".cache" / "wi2sar"))
    path = os.environ.get("WI2SAR_JAX_CACHE", base if base.lower() == "off" else str(Path(base) / "jax"))
    if path.lower() == "off":
        return None
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def run_mission(sc: Scenario, out_dir: str | Path, seed: int | None = None, vehicle: str = "sim",
                speed: float | None = None, progress: bool = True, tick_s: float = 0.2,
                decide_s: float = 1.0, write_pictures: bool = True, explore_rate_hz: float = 2.0,
                radio=None) -> dict:
    """Fly one mission; returns the JSON-able result (see ``wi2sar mission --help``).

    A fully simulated mission (built-in vehicle and radio world) runs pinned to one CPU
    (:mod:`wi2sar.mission.cpu`; ``cpu`` in the result), its previous affinity restored afterwards."""
    from wi2sar.mission import cpu

    token = cpu.pin() if vehicle == "sim" and radio is None else None
    try:
        result = _run_mission(sc, out_dir, seed, vehicle, speed, progress, tick_s, decide_s, write_pictures,
                              explore_rate_hz, radio)
    finally:
        cpu.unpin(token)
    result["cpu"] = token[0] if token is not None else None
    return result


def _run_mission(sc: Scenario, out_dir: str | Path, seed: int | None, vehicle: str, speed: float | None,
                 progress: bool, tick_s: float, decide_s: float, write_pictures: bool, explore_rate_hz: float,
                 radio) -> dict:
    """The body of :func:`run_mission`.

    ``vehicle``: "sim" = the built-in vehicle, lock-step, homed at the plan's first waypoint; else a MAVLink
    connection (``--vehicle CONN``, e.g. ArduPilot SITL): the scenario is placed around that autopilot's home
    (its centre moved so the home sits at the plan's first waypoint; "placed" in ``mission.jsonl``).

    ``radio``: None = the simulated ``RadioWorld``; else a source with its interface (``mission.live.FrameSource``:
    live monitor capture + hostapd, or replayed captures) -- everything after the frame bytes is the same."""
    import jax  # noqa: F401 -- import before timing (first import is slow)

    enable_compile_cache()

    from wi2sar.array import load_layout
    from wi2sar.flight.guidance import GuidanceState, TargetQueue, guidance_step
    from wi2sar.flight.link import LinkError
    from wi2sar.mission.estimation import Estimator, Fusion, load_beam
    from wi2sar.mission.guide import (
        REQUEUE_AFTER_S,
        guidance_params,
        may_approach,
        resume_item,
        survey,
        survey_complete,
        vehicle_state,
    )
    from wi2sar.mission.guide import estimate as to_estimate
    from wi2sar.mission.vehicles import MavVehicle, placed_center, placed_scenario
    from wi2sar.runtime import nicmap, wpa
    from wi2sar.runtime.aggregate import SnapshotAggregator
    from wi2sar.runtime.frame import MalformedFrame, mac_bytes, mac_str
    from wi2sar.runtime.handshake import HandshakeTracker
    from wi2sar.runtime.radiotap import parse_frame
    from wi2sar.runtime.records import PcapngRing
    from wi2sar.runtime.targets import TargetRegistry
    from wi2sar.sim.channel import Beam, working_range_m
    from wi2sar.sim.world import Pose, RadioWorld

    seed = sc.meta.seed if seed is None else int(seed)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create ({exc.strerror})") from None
    wall0 = time.perf_counter()
    timer = _Timer()
    # a real flight (live radios or an external autopilot) writes every line at once; the simulated one, at 100x
    # real time, gathers them for a quarter of a wall second (flushed on every exit path below)
    flush_s = 0.25 if radio is None and vehicle == "sim" else 0.0
    log = JsonLog(out / "mission.jsonl", flush_s)
    dlog = JsonLog(out / "decisions.jsonl", flush_s)
    slog = JsonLog(out / "snapshots.jsonl", flush_s)
    layout = load_layout(sc.resolve(sc.drone.layout))
    template, beam_desc = load_beam(sc)
    world = RadioWorld(sc, layout, seed, beam=Beam(layout.look_dirs(), template)) if radio is None else radio
    estimator = Estimator(template, layout)
    fusion = Fusion()
    nmap = nicmap.from_layout(layout, macs=dict(world.bssids))
    registry = TargetRegistry(tuple(n.ssid.encode() for n in sc.networks))
    tracker = HandshakeTracker({n.ssid.encode(): wpa.pmk(n.passphrase, n.ssid) for n in sc.networks})
    agg = SnapshotAggregator(nmap, layout, timeout_s=0.05, accept=registry.proven)
    ring = PcapngRing(out, list(world.nic_ids), prefix="frames")
    range_los_m = working_range_m(15.0, sc.radio.sensitivity_dbm, sc.radio.freq_hz)
    range_nlos_m = working_range_m(15.0, sc.radio.sensitivity_dbm, sc.radio.freq_hz, excess_db=NLOS_EXCESS_DB)
    reliable = sc.search.reliable_range_m or working_range_m(15.0, sc.radio.sensitivity_dbm, sc.radio.freq_hz)
    spacing = sc.search.spacing_m or 2 * math.sqrt(max(reliable**2 - sc.drone.alt_m**2, 1.0))
    splan, items = survey(sc, spacing)  # the flight stage's survey, flown as a MAVLink mission in AUTO
    plan = np.c_[splan.waypoints_ne_m, np.full(len(splan.waypoints_ne_m), -sc.drone.alt_m)]
    gp = guidance_params(sc)
    ground_down_m = -sc.area.terrain_height_m
    log.write("start", 0.0, scenario=sc.meta.name, source=sc.source, seed=seed, vehicle=vehicle, beam=beam_desc,
              layout=str(sc.resolve(sc.drone.layout)), template=str(sc.resolve(sc.drone.template))
              if sc.drone.template else "", tick_s=tick_s, decide_s=decide_s, plan_ned=np.round(plan, 3).tolist(),
              guide=gp._asdict(), speed_ms=sc.drone.speed_ms, ground_down_m=ground_down_m, mission_items=len(items),
              nics=list(world.nic_ids), spacing_m=splan.spacing_m, legs=len(splan.legs_ne_m),
              detection=splan.detection,
              networks=[n.ssid for n in sc.networks], victims=len(sc.victims), bystanders=len(world.stations)
              - len(sc.victims), faults=[f.kind for f in sc.faults])
    tlog = None
    try:
        from wi2sar.flight.telemetry_log import TelemetryLog

        tlog = TelemetryLog(out / "telemetry.jsonl", flush_s=flush_s)
    except Exception:  # noqa: BLE001 -- telemetry logging is optional
        tlog = None
    home_ne = (float(plan[0][0]), float(plan[0][1]))
    try:
        veh = MavVehicle(sc.area.center_lat_deg, sc.area.center_lon_deg, home_ne,
                         conn=None if vehicle == "sim" else vehicle, log=tlog)
    except Exception as exc:  # noqa: BLE001 -- LinkError or socket errors: one line for the user
        raise UserError(f"--vehicle {vehicle}: cannot connect ({exc})") from None
    veh.ready()
    if not veh.sim:  # a real autopilot: the scenario is placed around its home (geometry relative to the centre)
        home = veh.home()
        sc = placed_scenario(sc, *placed_center(home[0], home[1], home_ne))
        veh.place(sc.area.center_lat_deg, sc.area.center_lon_deg)
        splan, items = survey(sc, spacing)
        log.write("placed", 0.0, home_lat_deg=home[0], home_lon_deg=home[1], home_ne_m=list(home_ne),
                  center_lat_deg=sc.area.center_lat_deg, center_lon_deg=sc.area.center_lon_deg)
    veh.take_off(sc.drone.alt_m)
    from wi2sar.mission.estimation import BATCHES

    for b in BATCHES:  # compile the jitted search (each padded batch size) and the fusion before the clock runs
        estimator.body(np.tile(np.linspace(-85.0, -60.0, layout.n), (b, 1)))
    warm = np.linspace(-85.0, -60.0, layout.n)[None]
    fusion.update(b"warm-up", estimator.world(np.zeros(1), warm, np.eye(3)[None]), 0.0)
    fusion.reset(b"warm-up")
    try:  # exploration: the survey uploaded as a mission and flown in AUTO (as ``wi2sar fly survey``)
        veh.link.upload_mission(items)
        veh.link.set_mode("AUTO")
    except LinkError as exc:
        raise UserError(f"--vehicle {vehicle}: survey upload / AUTO refused ({exc})") from None
    t0 = veh.now()
    auto_since = t0
    if hasattr(world, "zero"):
        world.zero(0.0)
    wall_loop0 = time.perf_counter()
    cpu_loop0 = time.process_time()
    log.write("takeoff-done", 0.0, vehicle_t_s=t0)
    timer.add("startup", wall0)
    gc.freeze()  # startup's objects (JAX, templates, tables) are permanent: the collector stops re-scanning them
    gc_threshold = gc.get_threshold()
    gc.set_threshold(max(gc_threshold[0], 20_000), *gc_threshold[1:])  # frames and messages are short-lived

    tracks: dict[bytes, Track] = {}
    first_heard: dict[bytes, float] = {}
    truth_in_range: dict[str, float] = {}
    n_victims = sum(1 for st in world.stations if st.victim)
    counters = defaultdict(int)
    nic_last: dict[str, float] = {n: 0.0 for n in world.nic_ids}
    nic_silent: set[str] = set()
    faults_seen: list[dict] = []
    link_was_ok = True
    phase, target, gstate = "explore", None, GuidanceState.initial()
    queue = TargetQueue()
    first_wp_seq = len(items) - len(splan.waypoints_ne_m)
    resume_seq, last_fed, world_end = first_wp_seq, -math.inf, 0.0
    track_xy: list[tuple[float, float, float, float]] = []  # t, n, e, alt
    next_decide = 0.0
    pending: dict[bytes, list] = defaultdict(list)  # estimates waiting for their target's next fusion step
    last_fused: dict[bytes, float] = {}
    max_targets = sc.search.max_targets
    mav_faults = [f for f in sc.faults if f.kind == "mavlink-loss"]
    end_reason = "duration"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(sc.meta.duration_s), unit="sim s", file=sys.stderr, leave=False,
                   desc=f"mission {sc.meta.name}")
    last_bar = 0
    try:
        while True:
            t = veh.now()
            rel_t = t - t0
            if rel_t >= sc.meta.duration_s:
                break
            tw = timer.mark()
            pos_true, rot_true = veh.truth_pose()
            t_from = world_end if 0.0 <= rel_t - world_end < 5.0 else rel_t  # mode changes advance the clock
            caps = world.step(t_from, rel_t + tick_s, Pose(pos_true, rot_true))
            world_end = rel_t + tick_s
            tw = timer.add("radio world", tw)
            rep = veh.reported()
            snaps = []
            if radio is not None:  # live: hostapd's own view (a completed 4-way handshake proves the PSK too)
                for conf in world.poll():
                    log.write("fault", rel_t, what=f"hostapd {conf} exited; restarted")
                for ssid, ev in world.hostapd_events():
                    log.write("hostapd", rel_t, name=ev.name, mac=ev.mac)
                    if ev.name in ("AP-STA-CONNECTED", "EAPOL-4WAY-HS-COMPLETED") and ev.mac:
                        sta = mac_bytes(ev.mac)
                        if sta not in registry.proven:
                            registry.prove(sta, ssid, "hostapd", rel_t)
                            tracks[sta] = Track(sta, ssid.decode(), rel_t, first_heard.get(sta, rel_t))
                            log.write("proven", rel_t, mac=ev.mac, ssid=ssid.decode(), method="hostapd")
            proven, push = registry.proven, agg.push  # (a set mutated in place; bound once per tick)
            n_ok = 0
            for nic, t_c, data in caps:
                try:
                    fr = parse_frame(data)
                except MalformedFrame:
                    counters["malformed"] += 1
                    continue
                n_ok += 1
                nic_last[nic] = t_c
                ta = fr.ta
                if ta is not None and ta not in first_heard:
                    first_heard[ta] = t_c
                for proof in tracker.push(t_c, fr):
                    if proof.sta not in proven:
                        registry.prove(proof.sta, proof.ssid, "m2-mic", t_c, proof.bssid)
                        tracks[proof.sta] = Track(proof.sta, proof.ssid.decode(), t_c,
                                                  first_heard.get(proof.sta, t_c))
                        log.write("proven", t_c, mac=mac_str(proof.sta), ssid=proof.ssid.decode(),
                                  bssid=mac_str(proof.bssid), method="m2-mic")
                if ta in proven or fr.eapol is not None:
                    ring.write(nic, t_c, data)
                    registry.heard(ta, t_c)
                    tr = tracks.get(ta)
                    if tr is not None:
                        tr.last_heard_s = t_c
                        if tr.quiet:
                            tr.quiet = False
                            log.write("recovered", t_c, what=f"target {mac_str(ta)} heard again")
                got = push(nic, t_c, fr)
                if got:
                    snaps += got
            counters["frames"] += n_ok
            snaps += agg.flush(rel_t + tick_s)
            tw = timer.add("parse + handshake + aggregate", tw)
            for tr in tracks.values():  # a proven target that stops transmitting
                if not tr.quiet and tr.located_s is None and rel_t - max(tr.last_heard_s, tr.proven_s) > 15.0:
                    tr.quiet = True
                    log.write("fault", rel_t, what=f"target {mac_str(tr.mac)} silent for 15 s (out of range or "
                              "stopped transmitting); its estimate ages, guidance holds then resumes the survey")
                    faults_seen.append({"t_s": round(rel_t, 2), "what": f"target {mac_str(tr.mac)} silent"})
            # NIC health: every monitor hears its own AP's beacons at 10 Hz; nothing for 2 s = a silent NIC
            for nic, last in nic_last.items():
                if rel_t - last > 2.0 and nic not in nic_silent:
                    nic_silent.add(nic)
                    log.write("fault", rel_t, what=f"NIC {nic} silent since {last:.1f} s; snapshots continue "
                              "from the other NICs")
                    faults_seen.append({"t_s": round(rel_t, 2), "what": f"nic {nic} silent"})
                elif nic in nic_silent and rel_t - last < 1.0:
                    nic_silent.discard(nic)
                    log.write("recovered", rel_t, what=f"NIC {nic} reports frames again")
            if counters["malformed"] and counters["malformed"] != counters.get("_malformed_logged", 0):
                log.write("fault", rel_t, what=f"{counters['malformed'] - counters.get('_malformed_logged', 0)} "
                          "malformed frames rejected (counted, loop continues)")
                if not counters.get("_malformed_logged"):
                    faults_seen.append({"t_s": rel_t, "what": "malformed frames"})
                counters["_malformed_logged"] = counters["malformed"]
            # estimates: every snapshot of the target being approached (up to 8 per tick); targets not being
            # approached at most explore_rate_hz (their first directions, for the map and the queue)
            used, per_tick = [], defaultdict(int)
            for s in snaps:
                tr = tracks.get(s.ta)
                if tr is None:
                    continue
                if phase == "guide" and s.ta == target:
                    if per_tick[s.ta] < 8:
                        used.append(s)
                        per_tick[s.ta] += 1
                elif s.t_s - tr.last_est_s >= 1.0 / explore_rate_hz:
                    used.append(s)
                    tr.last_est_s = s.t_s
            counters["snapshots_skipped"] += len(snaps) - len(used)
            snaps = used
            if snaps and rep.pos_ned is not None:
                tt = np.array([s.t_s for s in snaps])
                rss = np.stack([s.rss_dbm for s in snaps])
                rots = np.repeat(rep.rotation[None], len(snaps), axis=0)
                ests = estimator.world(tt, rss, rots)
                tw = timer.add("estimator", tw)
                for e in ests:
                    s = snaps[e.k]
                    tr = tracks.get(s.ta)
                    if tr is None:
                        continue
                    tr.snapshots += 1
                    pending[s.ta].append((e, {"ta": mac_str(s.ta), "seq": s.seq, "est_t_s": round(rel_t, 4),
                                              "est_k": e.k, "est_n": len(snaps), "t_exact": e.t_s,
                                              "rss_dbm": [None if v != v else float(v) for v in s.rss_dbm],
                                              "rotation": rep.rotation.ravel().tolist(),
                                              "pos_ned": np.round(rep.pos_ned, 3).tolist()}))
            # fusion: the approached target every tick, the others once per decision period (batched)
            if pending and rep.pos_ned is not None:
                speed_now = float(np.linalg.norm(rep.vel_ned[:2]))
                for ta in list(pending):
                    if (phase == "guide" and ta == target) or rel_t - last_fused.get(ta, -math.inf) >= decide_s:
                        lst = sorted(pending.pop(ta), key=lambda x: x[0].t_s)
                        fusion.update(ta, [e for e, _ in lst], speed_now)
                        last_fused[ta] = rel_t
                        for e, d in lst:
                            slog.write("snapshot", e.t_s, fused_t_s=round(rel_t, 4), speed_ms=speed_now, **d)
                tw = timer.add("fusion", tw)
            # link health and injected MAVLink loss
            for f in mav_faults:
                if f.start_s <= rel_t < f.start_s + tick_s and veh.drop_link(f.duration_s):
                    log.write("fault-injected", rel_t, what=f"MAVLink link dropped for {f.duration_s:g} s")
            ok = veh.link_ok()
            if ok != link_was_ok:
                log.write("fault" if not ok else "recovered", rel_t,
                          what="MAVLink link lost: holding decisions, vehicle failsafe applies" if not ok
                          else "MAVLink link back: commanding resumes")
                if not ok:
                    faults_seen.append({"t_s": rel_t, "what": "mavlink link lost"})
                link_was_ok = ok
            # decisions (only from what the autopilot reported and the fused estimates)
            if rel_t >= next_decide and rep.pos_ned is not None and ok:
                next_decide = rel_t + decide_s
                pos = rep.pos_ned
                tel = veh.link.telemetry
                track_xy.append((rel_t, float(pos[0]), float(pos[1]), float(-pos[2])))
                if sc.search.guided and max_targets != -1:
                    for m, tr in tracks.items():
                        if may_approach(rel_t, fusion.latest.get(m), tr.lost_until_s, tr.located_s is not None):
                            queue.add(mac_str(m), tr.proven_s)
                if phase == "explore":
                    if survey_complete(tel, auto_since, len(items) - 1):
                        end_reason = "plan complete"
                        log.write("phase", rel_t, phase="plan complete")
                        break
                    nxt = queue.active
                    if nxt is None and tel.mode == "GUIDED" and veh.link.may_command:  # a failed resume: retry
                        try:
                            veh.link.set_current_item(resume_seq)
                            veh.link.set_mode("AUTO")
                            auto_since = veh.now()
                        except LinkError as exc:
                            log.write("fault", rel_t, what=f"AUTO refused on resume ({exc}); retrying")
                    if nxt is not None:
                        try:  # interrupt the survey: GUIDED stops at the stopping point
                            seq_now = int(tel.mission_seq)
                            veh.link.set_mode("GUIDED")
                            resume_seq = resume_item(seq_now, first_wp_seq)
                            phase, target, gstate, last_fed = "guide", mac_bytes(nxt), GuidanceState.initial(), \
                                -math.inf
                            log.write("phase", rel_t, phase="guide", target=nxt, resume_seq=resume_seq)
                        except LinkError as exc:
                            log.write("fault", rel_t, what=f"GUIDED refused ({exc}); survey continues")
                    if phase == "explore":
                        for m, tr in tracks.items():
                            est = fusion.latest.get(m)
                            if est is not None and tr.located_s is None and rel_t - est.t_s < decide_s:
                                tr.estimates.append((rel_t, float(pos[0]), float(pos[1]), est.bearing_rad,
                                                     est.el_rad, est.quality))
                        dlog.write("decision", rel_t, phase="explore", target=None, pos_ned=np.round(pos, 3).tolist(),
                                   kind="auto", vel_ned_ms=[0.0, 0.0, 0.0], target_ned_m=None,
                                   reason=f"survey item {tel.mission_seq}", wp=int(tel.mission_seq))
                if phase == "guide":
                    est = fusion.latest.get(target)
                    fresh = est is not None and est.t_s > last_fed
                    if fresh:
                        last_fed = est.t_s
                        tracks[target].estimates.append((rel_t, float(pos[0]), float(pos[1]), est.bearing_rad,
                                                         est.el_rad, est.quality))
                    vs = vehicle_state(rel_t, pos, rep.vel_ned, ground_down_m)
                    gstate, cmd = guidance_step(gstate, to_estimate(est) if fresh else None, vs, gp)
                    tm = cmd.target_ned_m
                    dlog.write("decision", rel_t, phase="guide", target=mac_str(target),
                               pos_ned=np.round(pos, 3).tolist(), vel_rep=np.round(rep.vel_ned, 3).tolist(),
                               est_t_s=est.t_s if fresh else None,
                               est=[round(math.degrees(est.bearing_rad), 2), round(math.degrees(est.el_rad), 2),
                                    round(est.quality, 4)] if fresh else None, kind=cmd.kind,
                               vel_ned_ms=list(cmd.vel_ned_ms), yaw_rad=cmd.yaw_rad,
                               target_ned_m=None if tm is None else [tm[0], tm[1], ground_down_m], reason=cmd.reason,
                               high=gstate.high_count, wp=resume_seq)
                    if cmd.kind in ("velocity", "hold"):
                        veh.velocity(np.array(cmd.vel_ned_ms), cmd.yaw_rad)
                    else:
                        tr = tracks[target]
                        veh.velocity(np.zeros(3))
                        if cmd.kind == "located":
                            tr.located_s, tr.uncertainty_m = rel_t, cmd.uncertainty_m
                            tr.located_ned = (tm[0], tm[1], ground_down_m)
                            lat, lon, _ = veh.center.from_ned(tm[0], tm[1], 0.0)
                            done = [(float(la), float(lo)) for la, lo, _ in (veh.center.from_ned(
                                x.located_ned[0], x.located_ned[1], 0.0) for x in tracks.values()
                                if x.located_ned is not None)]
                            veh.report(float(lat), float(lon), float(cmd.uncertainty_m), len(done), done)
                            queue.done(mac_str(target), True, t_s=rel_t, lat_deg=float(lat), lon_deg=float(lon))
                            log.write("located", rel_t, mac=mac_str(target), lat_deg=float(lat), lon_deg=float(lon),
                                      uncertainty_m=cmd.uncertainty_m, reason=cmd.reason)
                        else:  # lost: back to exploration; queued again after REQUEUE_AFTER_S (fresh estimate)
                            tr.lost_until_s = rel_t + REQUEUE_AFTER_S
                            fusion.reset(target)
                            pending.pop(target, None)
                            queue.done(mac_str(target), False, t_s=rel_t, reason=cmd.reason)
                            log.write("phase", rel_t, phase="explore", why=f"target {mac_str(target)} lost: "
                                      f"{cmd.reason}")
                        n_loc = sum(1 for x in tracks.values() if x.located_s is not None)
                        if max_targets and n_loc >= max_targets:
                            end_reason = f"{n_loc} target(s) located"
                            break
                        nxt = queue.active
                        if nxt is not None:  # the next queued target, still in GUIDED
                            target, gstate, last_fed = mac_bytes(nxt), GuidanceState.initial(), -math.inf
                            log.write("phase", rel_t, phase="guide", target=nxt, resume_seq=resume_seq)
                        else:  # resume the survey where it was interrupted
                            phase, target = "explore", None
                            try:
                                veh.link.set_current_item(resume_seq)
                                veh.link.set_mode("AUTO")
                                auto_since = veh.now()
                                log.write("phase", rel_t, phase="explore", resume_seq=resume_seq)
                            except LinkError as exc:
                                log.write("fault", rel_t, what=f"AUTO refused on resume ({exc}); retrying")
            # truth for scoring only: when did the drone enter each victim's working range (the paper's
            # discovery latency: the artifact's fitted ranges, Fig. 10c, LoS or under canopy)?
            if len(truth_in_range) < n_victims:
                px, py, pz = (float(x) for x in pos_true)
                for st in world.stations:
                    if st.victim and st.name not in truth_in_range:
                        rng_m = range_nlos_m if st.canopy_m > 0 else range_los_m
                        dx, dy, dz = st.pos_ned[0] - px, st.pos_ned[1] - py, st.pos_ned[2] - pz
                        if math.sqrt(dx * dx + dy * dy + dz * dz) <= rng_m:
                            truth_in_range[st.name] = rel_t
            tw = timer.add("checks + decisions", tw)  # health checks, guidance, logs: every part of the loop is timed
            veh.advance(tick_s)
            tw = timer.add("vehicle + MAVLink", tw)
            if speed:
                lag = (veh.now() - t0) / speed - (time.perf_counter() - wall_loop0)
                if lag > 0:
                    time.sleep(lag)
            if bar is not None and int(rel_t) > last_bar:
                bar.update(int(rel_t) - last_bar)
                last_bar = int(rel_t)
    finally:
        gc.unfreeze()
        gc.set_threshold(*gc_threshold)
        if bar is not None:
            bar.close()
        sim_s = veh.now() - t0
        try:
            veh.finish()
        except Exception:  # noqa: BLE001
            pass
        ring.close()
        for lg in (log, dlog, slog, tlog):
            if lg is not None:
                lg.flush()

    wall_s = time.perf_counter() - wall0
    cpu_loop_s = time.process_time() - cpu_loop0
    targets = _score(sc, world, tracks, first_heard, truth_in_range, veh.center, 0.0)
    loop_s = sum(v for k, v in timer.s.items() if k != "startup")
    result = {
        "scenario": sc.meta.name, "seed": seed, "vehicle": vehicle, "beam": beam_desc,
        "sim_seconds": round(sim_s, 3), "wall_seconds": round(wall_s, 3),
        "speedup": round(sim_s / max(loop_s, 1e-9), 1), "loop_cpu_seconds": round(cpu_loop_s, 3),
        "speedup_cpu": round(sim_s / max(cpu_loop_s, 1e-9), 1), "end": end_reason,
        "targets": targets,
        "discovered": sum(1 for x in targets if x["proven"] and x["victim"]),
        "located": sum(1 for x in targets if x["located_s"] is not None and x["victim"]),
        "victims": len(sc.victims),
        "false_targets": sum(1 for x in targets if x["proven"] and not x["victim"]),
        "counters": {"frames": counters["frames"], "malformed": counters["malformed"],
                     "snapshots_skipped": counters["snapshots_skipped"], **world.counters,
                     "aggregator": dict(agg.counters), "handshake": dict(tracker.counters)},
        "faults": faults_seen,
        "time_s": {k: round(v, 3) for k, v in timer.s.items()},
        "cpu_s": {k: round(v, 3) for k, v in timer.cpu.items()},
        "out": str(out),
    }
    for st in world.stations:  # simulation truth, for the timeline and for debugging (never used to decide)
        log.write("truth", sim_s, name=st.name, victim=st.victim, mac=mac_str(st.mac),
                  pos_ned=np.round(st.pos_ned, 2).tolist(), events=[(round(a, 2), b) for a, b in st.events])
    log.write("end", sim_s, reason=end_reason, discovered=result["discovered"], located=result["located"],
              counters=result["counters"])
    log.close()
    dlog.close()
    slog.close()
    if tlog is not None:
        tlog.close()
    from wi2sar.mission.report import write_outputs

    write_outputs(out, sc, plan, track_xy, tracks, targets, world, veh.center, result, pictures=write_pictures)
    return result


def _score(sc, world, tracks, first_heard, in_range, center, t0) -> list[dict]:
    from wi2sar.runtime.frame import mac_str

    out = []
    victims = {st.mac: st for st in world.stations if st.victim}
    for st in victims.values():
        tr = tracks.get(st.mac)
        d = {"id": st.name, "mac": mac_str(st.mac), "victim": True, "proven": tr is not None,
             "first_heard_s": _r(first_heard[st.mac] - t0) if st.mac in first_heard else None,
             "proven_s": _r(tr.proven_s) if tr else None,
             "in_range_s": _r(in_range.get(st.name)),
             "discovery_latency_s": _r(tr.proven_s - in_range[st.name]) if tr and st.name in in_range else None,
             "located_s": None, "lat": None, "lon": None, "error_m": None, "uncertainty_m": None,
             "snapshots": tr.snapshots if tr else 0}
        if tr is not None and tr.located_ned is not None:
            lat, lon, _ = center.from_ned(tr.located_ned[0], tr.located_ned[1], 0.0)
            err = float(np.hypot(tr.located_ned[0] - st.pos_ned[0], tr.located_ned[1] - st.pos_ned[1]))
            d.update(located_s=_r(tr.located_s), lat=float(lat), lon=float(lon), error_m=_r(err),
                     uncertainty_m=_r(tr.uncertainty_m))
        out.append(d)
    for mac, tr in tracks.items():  # proven but not a victim: must never happen (bystanders cannot prove)
        if mac not in victims:
            out.append({"id": "unknown", "mac": mac_str(mac), "victim": False, "proven": True,
                        "first_heard_s": _r(tr.first_heard_s), "proven_s": _r(tr.proven_s), "in_range_s": None,
                        "discovery_latency_s": None, "located_s": _r(tr.located_s), "lat": None, "lon": None,
                        "error_m": None, "uncertainty_m": None, "snapshots": tr.snapshots})
    return out


def _r(x, nd: int = 2):
    return None if x is None else round(float(x), nd)


def default_out(sc: Scenario, seed: int) -> Path:
    return Path(os.getcwd()) / "missions" / f"{sc.meta.name}-seed{seed}"


__all__ = ["run_mission", "Track", "JsonLog"]
