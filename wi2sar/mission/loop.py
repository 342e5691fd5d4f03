"""The end-to-end mission: the paper's explore -> guide -> stop loop, made of parts with one job each.

    source   radio source: the simulated world, live monitor capture, or recorded per-NIC pcapng (mission.sources)
    pipeline parse -> handshake -> target registry -> snapshots (mission.pipeline)
    estimation  the one flight estimator and each target's ground-plane fusion (mission.estimation, wi2sar.doa)
    guide    explore (the survey in AUTO) / guide (GUIDED approach, orbit) / stop (located or lost) (mission.guide)
    vehicle  the autopilot link: the built-in vehicle, ArduPilot SITL or a real autopilot (mission.vehicles)
    recorder every log, the frame rings and the per-NIC captures (mission.recorder)

One clock, the vehicle's (the autopilot's time_boot_ms on an external autopilot, the lock-step simulation's on the
built-in vehicle): every ``tick_s`` the source delivers what the NICs received with the drone where it truly is,
the pipeline turns it into proofs and snapshots; once per ``decide_s`` estimation fuses the snapshots selected since
the last decision (each with the attitude and position the autopilot reported at its own capture time, and the NICs
that were listening when it was taken) and the guide decides from the beliefs and the report -- the beliefs are read
nowhere else, so one batched estimate and one fusion step per target replace one per tick. Nothing in the decision
path reads simulation truth; truth is only used afterwards, to score.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections import defaultdict
from concurrent import futures
from pathlib import Path
from typing import NamedTuple

import numpy as np

from wi2sar.errors import UserError
from wi2sar.sim.scenario import Scenario

NLOS_EXCESS_DB = 15.75  # the artifact's NLoS working ranges (fitted, wi2sar.sim.channel_fit.fit_air)


class _Timer:
    """Wall seconds per section (``s``) and CPU seconds of the loop's thread per section (``cpu``: on a shared
    machine the wall split depends on the load, the CPU split much less). The thread's clock, not the
    process's: reading the process CPU clock sums over every thread (XLA's pool included) and cost up to
    ~60 us a read while those threads were busy."""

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
    from wi2sar.cache import cache_dir

    base = cache_dir("jax")
    path = os.environ.get("WI2SAR_JAX_CACHE", "off" if base is None else str(base))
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
                radio=None, limits=None, settings=None, world_process: bool | None = None) -> dict:
    """Fly one mission; returns the JSON-able result (see ``wi2sar mission --help``).

    The parts are built first (:func:`_build`), then flown (:func:`_fly`). A fully simulated mission (built-in
    vehicle and radio world) flies pinned to one CPU (:mod:`wi2sar.cpu`; ``cpu`` in the result), after its
    world's tables and the jitted programs were built on all of them; the previous affinity is restored afterwards.
    ``limits``: the onboard ``[limits]`` (:class:`wi2sar.runtime.onboard.Limits`), honoured and set on the
    autopilot. ``vehicle``: "sim" = the built-in vehicle, lock-step, homed at the plan's first waypoint; else a
    MAVLink connection (``--vehicle CONN``, e.g. ArduPilot SITL): the scenario is placed around that autopilot's
    home (its centre moved so the home sits at the plan's first waypoint; "placed" in ``mission.jsonl``).
    ``radio``: None = the simulated ``RadioWorld``; else a source with its interface (:mod:`wi2sar.mission.sources`:
    live monitor capture + hostapd, or recorded per-NIC pcapng) -- everything after the frame bytes is the same.
    ``settings``: :class:`wi2sar.runtime.onboard.RuntimeSettings` (aggregation timeout, ring sizes; default: the
    source's, else the defaults). ``world_process``: a fully simulated mission's radio world in a process of its
    own (:mod:`wi2sar.sim.world_process`), each step computed while the vehicle flies the ticks that decide
    nothing; None: where a second CPU is free for it (a campaign's workers each fly on one CPU: False). The
    same decisions either way."""
    from wi2sar import cpu

    simulated = vehicle == "sim" and radio is None
    if world_process is None:
        from wi2sar.sim.world_process import available

        world_process = simulated and available()
    # with the world in a process of its own, this one is pinned to one CPU from the start and the world's built and
    # stepped on another (its build, ~0.3 s alone, took ~1 s beside the estimator's warm-up on both CPUs); with the
    # world here, after its tables and the jitted programs were built on all of them
    token = cpu.pin() if simulated and world_process else None
    try:
        parts = _build(sc, out_dir, seed, vehicle, tick_s, decide_s, radio, settings, world_process and simulated,
                       away_from=token)
    except BaseException:
        cpu.unpin(token)
        raise
    token = token or (cpu.pin() if simulated else None)
    apart = hasattr(parts.source, "step_begin")  # the world in its own process
    try:
        result = _fly(parts, vehicle, speed, progress, tick_s, decide_s, write_pictures, explore_rate_hz, limits)
    finally:
        cpu.unpin(token)
        if apart:
            parts.source.close()
    result["cpu"] = token[0] if token is not None else None
    result["world_process"] = apart
    return result


class _Parts(NamedTuple):
    """A mission's parts, built before anything flies (:func:`_build`): the scenario, the radio source, recorder,
    frame pipeline and estimation, the survey plan; ``wall0`` / ``timer`` time the startup."""

    sc: Scenario
    seed: int
    wall0: float
    timer: _Timer
    beam_desc: str
    source: object
    rec: object
    pipeline: object
    estimation: object
    spacing: float
    splan: object
    items: list
    plan: np.ndarray
    ground_down_m: float


def _build(sc: Scenario, out_dir: str | Path, seed: int | None, vehicle: str, tick_s: float, decide_s: float, radio,
           settings, world_process: bool = False, away_from=None) -> _Parts:
    """The parts of a mission (see :func:`run_mission`), the jitted estimator and fusion compiled. ``away_from``:
    (cpu, CPUs allowed) of this process, pinned: the world's process runs on another."""
    import jax  # noqa: F401 -- import before timing (first import is slow)

    enable_compile_cache()

    from wi2sar.array import load_layout
    from wi2sar.doa import DirectionFinder
    from wi2sar.doa.noise import load_noise
    from wi2sar.mission.estimation import Estimation, load_beam
    from wi2sar.mission.guide import guidance_params, survey
    from wi2sar.mission.pipeline import FramePipeline
    from wi2sar.mission.recorder import Recorder
    from wi2sar.runtime import nicmap, wpa
    from wi2sar.runtime.onboard import RuntimeSettings
    from wi2sar.sim.channel import working_range_m
    from wi2sar.sim.world import RadioWorld

    seed = sc.meta.seed if seed is None else int(seed)
    wall0 = time.perf_counter()
    timer = _Timer()
    settings = settings or getattr(radio, "settings", None) or RuntimeSettings()
    # --- the parts
    layout = load_layout(sc.resolve(sc.drone.layout))
    tpl = sc.drone.template or "analytic"
    template, beam_desc = load_beam(tpl if tpl == "analytic" else sc.resolve(tpl))
    noise = load_noise()  # the estimator's noise model, whose per-antenna offsets the world's hardware also has

    def estimator() -> Estimation:
        """The flight estimator, its jitted programs compiled (each padded batch size) and the fusion."""
        est = Estimation(DirectionFinder(template, layout, mount_rotation=sc.drone.mount_rotation(), noise=noise),
                         -sc.area.terrain_height_m, sc.radio.sensitivity_dbm)
        est.warm_up()
        return est

    # the world's lens is not the estimator's template: the same template plus this world's own beam errors, and
    # the hardware's calibrated per-antenna offsets (the ones the estimator's noise model corrects). In this
    # process, built before the estimator starts compiling: its beam errors are NumPy in ~200 short calls, each
    # waiting for the GIL while the estimator's tracing holds it (0.2-0.3 s alone took 0.9-1.6 s beside it); in a
    # world process, built there while this one compiles
    if radio is not None:
        source = radio
    elif world_process:
        from wi2sar.sim.world_process import WorldProcess

        source = WorldProcess(sc, layout, seed, template=template, offsets_db=noise.bias_for(layout.tags),
                              away_from=away_from)
    else:
        source = RadioWorld(sc, layout, seed, template=template, offsets_db=noise.bias_for(layout.tags))
    # built and compiled while the other parts are built: joined before anything connects
    warming = _background(estimator)
    try:
        # a real flight (live radios or an external autopilot) writes every line at once; the simulated one, at 100x
        # real time, gathers them for a quarter of a wall second (flushed on every exit path below)
        simulated = radio is None and vehicle == "sim"
        rec = Recorder(out_dir, source, 0.25 if simulated else 0.0, settings.ring_max_bytes, settings.ring_max_files)
        pmks = {n.ssid.encode(): wpa.pmk(n.passphrase, n.ssid) for n in sc.networks}
        pipeline = FramePipeline(pmks, nicmap.from_layout(layout, macs=dict(source.bssids)), layout,
                                 settings.aggregate_timeout_s)
        reliable = sc.search.reliable_range_m or working_range_m(15.0, sc.radio.sensitivity_dbm, sc.radio.freq_hz)
        spacing = sc.search.spacing_m or 2 * math.sqrt(max(reliable**2 - sc.drone.alt_m**2, 1.0))
        splan, items = survey(sc, spacing)  # the flight stage's survey, flown as a MAVLink mission in AUTO
        plan = np.c_[splan.waypoints_ne_m, np.full(len(splan.waypoints_ne_m), -sc.drone.alt_m)]
        ground_down_m = -sc.area.terrain_height_m
        # the vehicle link's modules (their MAVLink dialects: ~0.2 s) imported while the estimator compiles
        import wi2sar.flight.link  # noqa: F401
        if vehicle == "sim":
            import wi2sar.sim.mavlink_server  # noqa: F401
        futures.wait([warming])  # an error above does not leave XLA compiling while it unwinds
        # the compiles done before connecting: an external autopilot's link is not left unread (and the vehicle not
        # hovering unattended) while XLA compiles
        estimation = warming.result()  # re-raises the estimator's error (a bad mount rotation is a UserError)
    except BaseException:
        futures.wait([warming])
        if world_process:
            source.close()  # the world's process ends with the mission that failed to start
        raise

    rec.event("start", 0.0, scenario=sc.meta.name, source=sc.source, seed=seed, vehicle=vehicle, beam=beam_desc,
              layout=str(sc.resolve(sc.drone.layout)), template=beam_desc, tick_s=tick_s, decide_s=decide_s,
              plan_ned=np.round(plan, 3).tolist(), guide=guidance_params(sc)._asdict(), speed_ms=sc.drone.speed_ms,
              ground_down_m=ground_down_m, floor_dbm=estimation.floor_dbm, mission_items=len(items),
              nics=list(source.nic_ids),
              spacing_m=splan.spacing_m, legs=len(splan.legs_ne_m), detection=splan.detection,
              networks=[n.ssid for n in sc.networks], victims=len(sc.victims),
              bystanders=_n_stations(source) - len(sc.victims),
              faults=[f.kind for f in sc.faults],
              mount_rotation_deg=list(sc.drone.mount_rotation_deg), aggregate_timeout_s=settings.aggregate_timeout_s)
    return _Parts(sc, seed, wall0, timer, beam_desc, source, rec, pipeline, estimation, spacing, splan, items, plan,
                  ground_down_m)


def _n_stations(source) -> int:
    """The source's number of stations; the world's process knows it before its world is built."""
    n = getattr(source, "n_stations", None)
    return len(source.stations) if n is None else n


def _background(fn) -> futures.Future:
    """``fn()`` run in a daemon thread, as a future (``result()`` re-raises its error)."""
    fut: futures.Future = futures.Future()

    def run():
        try:
            fut.set_result(fn())
        except BaseException as exc:  # noqa: BLE001 -- handed to the caller
            fut.set_exception(exc)

    threading.Thread(target=run, name="wi2sar-warm-up", daemon=True).start()
    return fut


def _launch(parts: _Parts, vehicle: str, limits):
    """Connect the vehicle, check it is ready, place the scenario at an external autopilot's home, take off and
    start the survey in AUTO: (vehicle, scenario, survey plan, mission items). A refusal is one UserError line,
    after the vehicle is brought home and the logs are closed."""
    from wi2sar.flight.link import LinkError
    from wi2sar.mission.guide import survey
    from wi2sar.mission.vehicles import MavVehicle, placed_center, placed_scenario, sim_vehicle_params

    sc, seed, rec, spacing, splan, items, plan = (parts.sc, parts.seed, parts.rec, parts.spacing, parts.splan,
                                                  parts.items, parts.plan)
    home_ne = (float(plan[0][0]), float(plan[0][1]))
    try:
        veh = MavVehicle(sc.area.center_lat_deg, sc.area.center_lon_deg, home_ne,
                         conn=None if vehicle == "sim" else vehicle, log=rec.telemetry, limits=limits,
                         sim_params=sim_vehicle_params(sc, seed) if vehicle == "sim" else None)
    except Exception as exc:  # noqa: BLE001 -- LinkError or socket errors: one line for the user
        rec.close()
        rec.close_logs()
        raise UserError(f"--vehicle {vehicle}: cannot connect ({exc})") from None
    stage = "readiness / failsafes / limits"
    try:
        veh.ready()
        if not veh.sim:  # a real autopilot: the scenario is placed around its home (geometry relative to the centre)
            home = veh.home()
            sc = placed_scenario(sc, *placed_center(home[0], home[1], home_ne))
            veh.place(sc.area.center_lat_deg, sc.area.center_lon_deg)
            splan, items = survey(sc, spacing)
            rec.event("placed", 0.0, home_lat_deg=home[0], home_lon_deg=home[1], home_ne_m=list(home_ne),
                      center_lat_deg=sc.area.center_lat_deg, center_lon_deg=sc.area.center_lon_deg)
        veh.check_items(items)  # the survey inside the [limits] before anything flies (UserError)
        stage = "takeoff"
        veh.take_off(sc.drone.alt_m)
        stage = "survey upload / AUTO"  # exploration: the survey uploaded as a mission and flown in AUTO
        veh.start_survey(items)
    except (LinkError, UserError) as exc:
        rec.event("fault", 0.0, what=f"{stage} failed: {exc}")
        veh.finish()  # airborne: brought home and landed (bounded; failures recorded); on the ground: closed
        rec.close()
        rec.close_logs()
        if isinstance(exc, UserError):
            raise
        raise UserError(f"--vehicle {vehicle}: {stage} refused ({exc})") from None
    return veh, sc, splan, items


def _fly(parts: _Parts, vehicle: str, speed: float | None, progress: bool, tick_s: float, decide_s: float,
         write_pictures: bool, explore_rate_hz: float, limits) -> dict:
    """Launch (:func:`_launch`); the loop (radio, frames, estimation, decisions, vehicle) until the mission ends;
    the vehicle home; then the result and outputs (:func:`_result`)."""
    from wi2sar.doa.finder import flight_gc
    from wi2sar.mission.estimation import PoseHistory
    from wi2sar.mission.guide import MissionGuide
    from wi2sar.mission.score import RangeWatch
    from wi2sar.mission.targets import Track
    from wi2sar.sim.channel import working_range_m

    wall0, timer, source, rec, pipeline, estimation = (parts.wall0, parts.timer, parts.source, parts.rec,
                                                       parts.pipeline, parts.estimation)
    veh, sc, splan, items = _launch(parts, vehicle, limits)
    t0 = veh.now()
    veh.inject(sc.faults, t0)  # the built-in vehicle's injected link losses (the scenario's faults)
    poses = PoseHistory(veh.link, t0)  # what the autopilot reported, at each snapshot's own capture time
    tracks: dict[bytes, Track] = {}
    guide = MissionGuide(sc, veh, estimation, tracks, rec, items, len(items) - len(splan.waypoints_ne_m),
                         parts.ground_down_m, t0)
    watch = RangeWatch(source.stations, working_range_m(15.0, sc.radio.sensitivity_dbm, sc.radio.freq_hz),
                       working_range_m(15.0, sc.radio.sensitivity_dbm, sc.radio.freq_hz, excess_db=NLOS_EXCESS_DB))
    health = _Health(rec)
    if hasattr(source, "zero"):
        source.zero(0.0)
    wall_loop0, cpu_loop0 = time.perf_counter(), time.process_time()
    rec.event("takeoff-done", 0.0, vehicle_t_s=t0)
    timer.add("startup", wall0)
    restore_gc = flight_gc()  # startup's objects are permanent; frames and messages are short-lived
    end_reason, next_decide, counters = "duration", 0.0, defaultdict(int)
    pending: list = []  # (snapshot, listening antennas) selected since the last estimation
    ahead = hasattr(source, "step_begin")  # the world steps in its own process: the vehicle may fly ahead of it
    ticks = _Ticks(veh, source, health, timer, t0, sc.meta.duration_s, tick_s, ahead)
    bar = _bar(progress, sc)
    try:
        while True:  # --- the loop: the clock, and the parts in the paper's order
            tk = ticks.next(next_decide)
            if tk.end is not None:  # the duration, or the vehicle landed (whoever brought it down) / flight time
                if tk.end != "duration":
                    end_reason = tk.end
                    rec.event("phase", tk.rel_t, phase="end", why=tk.end)
                break
            rel_t, due, early = tk.rel_t, tk.due, tk.early
            watch.update(rel_t, tk.pos_true)  # the world (radio propagation) only, never a decision
            caps = ticks.captures(tk)
            tw = timer.mark()
            rec.captures(caps, tk.window[0])
            tw = timer.add("nic recording", tw)
            ev = pipeline.push(caps, rel_t + tick_s, _hostapd(source, rec, rel_t))
            rec.kept(ev.kept)
            health.frames(rel_t, ev, tracks, pipeline)
            tw = timer.add("parse + handshake + aggregate", tw)
            rep = tk.rep if early else veh.reported()
            if rep.pos_ned is not None:
                poses.add(rel_t, rep.pos_ned)
            listening = pipeline.listening()
            pending += ((s, listening) for s in _select(ev.snapshots, tracks, guide, explore_rate_hz, counters))
            if due and pending:  # estimation at the decisions' cadence: the beliefs are read only there
                _estimate(estimation, pending, poses, tracks, rec, rel_t)
                pending = []
            tw = timer.add("estimator + fusion", tw)
            ok = health.vehicle(rel_t, tk.vstate if early else health.read(veh))
            if due and rep.pos_ned is not None and ok:  # --- decisions, from reports and beliefs
                next_decide = rel_t + decide_s
                why = guide.decide(rel_t, rep)
                if why is not None:
                    end_reason = why
                    break
            tw = timer.add("checks + decisions", tw)
            if not early:
                veh.advance(tick_s)
                tw = timer.add("vehicle + MAVLink", tw)
            ticks.fly_ahead(next_decide)
            if speed:  # paced by this tick's end (the vehicle's clock may be ticks ahead: _Ticks)
                lag = ((rel_t + tick_s) if ahead else (veh.now() - t0)) / speed - (time.perf_counter() - wall_loop0)
                if lag > 0:
                    time.sleep(lag)
            if bar is not None and int(rel_t) > bar.n:
                bar.update(int(rel_t) - bar.n)
        if pending:  # the snapshots since the last decision are logged too (they decide nothing now)
            _estimate(estimation, pending, poses, tracks, rec, veh.now() - t0)
    finally:
        restore_gc()
        if bar is not None:
            bar.close()
        sim_s = veh.now() - t0
        veh.finish()  # RTL unless someone else has the vehicle, then landed and disarmed (never raises: recorded)
        rec.close(source.stations)
    return _result(parts, sc, vehicle, veh, guide, tracks, watch, health, counters, end_reason, sim_s, cpu_loop0,
                   write_pictures)


def _result(parts: _Parts, sc, vehicle: str, veh, guide, tracks: dict, watch, health, counters, end_reason: str,
            sim_s: float, cpu_loop0: float, write_pictures: bool) -> dict:
    """The mission's result (simulation truth only here, to score), its last events, and the outputs."""
    from wi2sar.mission.score import score
    from wi2sar.runtime.frame import mac_str

    seed, wall0, timer, beam_desc, source, rec, pipeline, plan = (parts.seed, parts.wall0, parts.timer,
                                                                  parts.beam_desc, parts.source, parts.rec,
                                                                  parts.pipeline, parts.plan)
    wall_s = time.perf_counter() - wall0
    cpu_loop_s = time.process_time() - cpu_loop0
    targets = score(source.stations, tracks, pipeline.first_heard, watch.entered, veh.center)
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
        "counters": {**pipeline.stats(), "snapshots_skipped": counters["snapshots_skipped"], **source.counters},
        "faults": health.seen,
        "flight": veh.summary(),
        "time_s": {k: round(v, 3) for k, v in timer.s.items()},
        "cpu_s": {k: round(v, 3) for k, v in timer.cpu.items()},
        "out": str(rec.out),
    }
    for st in source.stations:  # simulation truth, for the timeline and for debugging (never used to decide)
        rec.event("truth", sim_s, name=st.name, victim=st.victim, mac=mac_str(st.mac),
                  pos_ned=np.round(st.pos_ned, 2).tolist(), events=[(round(a, 2), b) for a, b in st.events])
    rec.event("end", sim_s, reason=end_reason, discovered=result["discovered"], located=result["located"],
              counters=result["counters"])
    rec.close_logs()
    from wi2sar.mission.report import write_outputs

    write_outputs(rec.out, sc, plan, guide.track_xy, tracks, targets, source, veh.center, result,
                  pictures=write_pictures)
    return result


def _bar(progress: bool, sc):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=int(sc.meta.duration_s), unit="sim s", file=sys.stderr, leave=False,
                desc=f"mission {sc.meta.name}")


class _Tick(NamedTuple):
    """A tick as it starts (:class:`_Ticks`): the vehicle clock ``rel_t`` (s since takeoff), ``end`` (why the loop
    ends here: "duration" or the vehicle's stop reason; None: it runs), the true pose (radio propagation only), the
    world step's window, whether it decides (``due``), and, where its vehicle tick was flown before its frames
    (``early``), what the vehicle reported and the link's state (:meth:`_Health.read`) just before."""

    rel_t: float
    end: str | None
    pos_true: np.ndarray | None = None
    rot_true: np.ndarray | None = None
    window: tuple[float, float] = (0.0, 0.0)
    due: bool = True
    early: bool = False
    rep: object = None
    vstate: tuple | None = None


class _Ticks:
    """The loop's ticks, each read as it starts (:class:`_Tick`). With the radio world in a process of its own
    (``ahead``, :mod:`wi2sar.sim.world_process`) the vehicle flies ahead through the ticks that decide nothing (it
    needs none of their frames), up to the next tick that decides: each of those ticks is read (its report and link
    state first, as the tick reads them), its world step requested and its vehicle tick flown, so the world computes
    the steps back to back while this process turns their frames into snapshots, tick by tick, in order. Every tick
    is the one the loop would read without flying ahead: the same decisions."""

    MAX_AHEAD = 16  # ticks read ahead at most (a decision every second, 0.2 s ticks: 4 ticks between decisions)

    def __init__(self, veh, source, health, timer, t0: float, duration_s: float, tick_s: float, ahead: bool):
        from collections import deque

        self.veh, self.source, self.health, self.timer = veh, source, health, timer
        self.t0, self.duration_s, self.tick_s, self.ahead = t0, duration_s, tick_s, ahead
        self.world_end = 0.0
        self.queue: deque[_Tick] = deque()

    def _read(self, next_decide: float) -> _Tick:
        """The tick that starts now; ahead, its world step is requested and, unless it decides, its vehicle tick
        flown."""
        from wi2sar.sim.world import Pose

        veh, timer = self.veh, self.timer
        rel_t = veh.now() - self.t0
        if rel_t >= self.duration_s:
            return _Tick(rel_t, "duration")
        why = veh.stop_reason()
        if why is not None:
            return _Tick(rel_t, why)
        tw = timer.mark()
        pos_true, rot_true = veh.truth_pose()
        window = _world_window(rel_t, self.world_end, self.tick_s)
        self.world_end = window[1]
        due = rel_t >= next_decide - 0.5 * self.tick_s  # the tick nearest the due time (sums of ticks drift)
        if self.ahead:
            self.source.step_begin(*window, Pose(pos_true, rot_true))
        tw = timer.add("radio source", tw)
        if not self.ahead or due:  # its vehicle tick flies after its frames (a deciding tick: after its decisions)
            return _Tick(rel_t, None, pos_true, rot_true, window, due)
        rep, vstate = veh.reported(), self.health.read(veh)
        veh.advance(self.tick_s)
        timer.add("vehicle + MAVLink", tw)
        return _Tick(rel_t, None, pos_true, rot_true, window, due, True, rep, vstate)

    def fly_ahead(self, next_decide: float) -> None:
        """Read the ticks ahead up to the next one that decides (or ends), when the world runs apart."""
        q = self.queue
        while self.ahead and len(q) < self.MAX_AHEAD and (not q or (q[-1].early and q[-1].end is None)):
            q.append(self._read(next_decide))

    def next(self, next_decide: float) -> _Tick:
        """The next tick: read ahead already, else now."""
        return self.queue.popleft() if self.queue else self._read(next_decide)

    def captures(self, tk: _Tick) -> list:
        """The tick's captures: its world step (requested when it was read, where the world runs apart)."""
        from wi2sar.sim.world import Pose

        tw = self.timer.mark()
        caps = self.source.step_end() if self.ahead else self.source.step(*tk.window, Pose(tk.pos_true, tk.rot_true))
        self.timer.add("radio source", tw)
        return caps


def _world_window(rel_t: float, world_end: float, tick_s: float) -> tuple[float, float]:
    """The world's step of the tick at ``rel_t``: [t_from, t_to) s, from where the last step ended (a mode change
    that advanced the clock by 5 s or more, or back, starts it at ``rel_t``)."""
    return (world_end if 0.0 <= rel_t - world_end < 5.0 else rel_t), rel_t + tick_s


def _hostapd(source, rec, t_s: float) -> list:
    """A live source's hostapd view: restarts logged as faults, station events logged and handed on."""
    if not hasattr(source, "hostapd_events"):
        return []
    for conf in source.poll():
        rec.event("fault", t_s, what=f"hostapd {conf} exited; restarted")
    events = source.hostapd_events()
    for _, ev in events:
        rec.event("hostapd", t_s, name=ev.name, mac=ev.mac)
    return events


def _estimate(estimation, pending: list, poses, tracks: dict, rec, t_s: float) -> None:
    """Estimate and fuse the (snapshot, listening) pairs ``pending`` at mission time ``t_s``; log each snapshot."""
    from wi2sar.runtime.frame import mac_str

    for e in estimation.update(pending, poses.pose_at):
        tracks[e.target].snapshots += e.heard > 0
        rec.snapshot(e.t_s, ta=mac_str(e.target), fused_t_s=t_s, t_exact=e.t_s,
                     rss_dbm=[None if v != v else float(v) for v in e.rss_dbm], heard=e.heard,
                     censored=np.flatnonzero(e.censored).tolist(), u_world=np.round(e.u_world, 5).tolist(),
                     quality=round(e.quality, 4), rotation=e.rotation.ravel().tolist(), pos_ned=e.pos_ned.tolist())


def _select(snaps, tracks, guide, explore_rate_hz: float, counters) -> list:
    """Which snapshots are estimated: every one of the approached target (up to 8 a tick); the others at most
    ``explore_rate_hz`` (their beliefs, for the queue and the map)."""
    used, per_tick = [], defaultdict(int)
    for s in snaps:
        tr = tracks.get(s.ta)
        if tr is None:
            continue
        if guide.phase == "guide" and s.ta == guide.target:
            if per_tick[s.ta] < 8:
                used.append(s)
                per_tick[s.ta] += 1
        elif s.t_s - tr.last_est_s >= 1.0 / explore_rate_hz:
            used.append(s)
            tr.last_est_s = s.t_s
    counters["snapshots_skipped"] += len(snaps) - len(used)
    return used


class _Health:
    """Faults the mission watches for, logged once when they start and once when they end: proofs and silent
    targets, the pipeline's health (NICs, malformed frames), the MAVLink link, and who commands the vehicle."""

    def __init__(self, rec):
        self.rec = rec
        self.seen: list[dict] = []
        self.link_was_ok = True
        self.ctl_was: str | None = None

    def _fault(self, t_s: float, what: str, short: str) -> None:
        self.rec.event("fault", t_s, what=what)
        self.seen.append({"t_s": round(t_s, 2), "what": short})

    def frames(self, t_s: float, ev, tracks, pipeline) -> None:
        from wi2sar.mission.targets import Track
        from wi2sar.runtime.frame import mac_str

        for p in ev.proven:
            tracks[p.sta] = Track(p.sta, p.ssid.decode(), p.t_s, pipeline.first_heard.get(p.sta, p.t_s))
            self.rec.event("proven", p.t_s, mac=mac_str(p.sta), ssid=p.ssid.decode(),
                           bssid=mac_str(p.bssid) if p.bssid else None, method=p.method)
        for ta, t_h in ev.heard.items():
            tr = tracks.get(ta)
            if tr is not None:
                tr.last_heard_s = t_h
                if tr.quiet:
                    tr.quiet = False
                    self.rec.event("recovered", t_h, what=f"target {mac_str(ta)} heard again")
        for tr in tracks.values():  # a proven target that stops transmitting
            if not tr.quiet and tr.located_s is None and t_s - max(tr.last_heard_s, tr.proven_s) > 15.0:
                tr.quiet = True
                self._fault(t_s, f"target {mac_str(tr.mac)} silent for 15 s (out of range or stopped transmitting); "
                            "its belief ages, guidance holds then resumes the survey", f"target {mac_str(tr.mac)} "
                            "silent")
        for kind, what in ev.health:
            if kind == "fault":
                short = what.split(";")[0].split(" since")[0].lower() if what.startswith("NIC") else "malformed frames"
                if short not in {f["what"] for f in self.seen}:
                    self.seen.append({"t_s": round(t_s, 2), "what": short})
            self.rec.event(kind, t_s, what=what)

    @staticmethod
    def read(veh) -> tuple[bool, str | None]:
        """The vehicle's state for :meth:`vehicle`: (link up, who else commands it or None)."""
        return veh.link_ok(), veh.control()

    def vehicle(self, t_s: float, state: tuple[bool, str | None]) -> bool:
        """Is the mission in command? (the link is up, and nobody else -- pilot, GCS, failsafe, fence -- flies it);
        ``state``: :meth:`read` of the vehicle, this tick."""
        ok, ctl = state
        if ok != self.link_was_ok:
            self.rec.event("fault" if not ok else "recovered", t_s,
                           what="MAVLink link lost: holding decisions, vehicle failsafe applies" if not ok
                           else "MAVLink link back: commanding resumes")
            if not ok:
                self.seen.append({"t_s": t_s, "what": "mavlink link lost"})
            self.link_was_ok = ok
        if ctl != self.ctl_was:
            self.rec.event("fault" if ctl else "recovered", t_s, what=f"vehicle: {ctl}" if ctl else
                           f"vehicle: the mission commands again ({self.ctl_was} is over)")
            if ctl:
                self.seen.append({"t_s": round(t_s, 2), "what": f"vehicle: {ctl}"})
            self.ctl_was = ctl
        return ok and ctl is None


def default_out(sc: Scenario, seed: int) -> Path:
    return Path(os.getcwd()) / "missions" / f"{sc.meta.name}-seed{seed}"


__all__ = ["run_mission"]
