"""The mission's guidance: the paper's explore -> guide -> stop loop, as one part (:class:`MissionGuide`).

- **explore**: the survey (``flight.planner.survey_plan``) uploaded as a MAVLink mission and flown in AUTO;
- **guide**: a proven target with a fresh belief interrupts it (GUIDED); ``flight.guidance.guidance_step`` turns the
  target's belief (:mod:`wi2sar.mission.estimation`) into velocity setpoints, an orbit of the estimate and the
  stop decision;
- **stop**: located (the posterior mean and its radius90 reported to the GCS), or lost (the survey resumes at the
  interrupted item; the target may be queued again), then the next queued target (``flight.guidance.TargetQueue``)
  or the survey.

Decisions come from what the autopilot reported and the beliefs only, never from simulation truth. The constants
below are chosen on training seeds (design/mission_study.md says which).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from wi2sar.flight.guidance import GuidanceParams, VehicleState

# Chosen on training seeds (design/mission_study.py: seeds 100-119 of both paper scenarios; scored on 0-19)
MIN_QUALITY = 0.0  # the fused belief's quality is not a gate: its radius is
TRUST_RADIUS_M = 40.0  # fly to the posterior mean once its 90 % radius is below this
LOCATE_RADIUS_M = 6.0  # located: radius90 at most this ...
STOP_DIST_M = 4.0  # ... with the drone this close to the mean ...
MIN_PACKETS = 10  # ... after this many packets
DESCEND_DIST_M = 40.0  # descend to the final altitude within this of the trusted mean
HOLD_AFTER_S, LOST_AFTER_S = 8.0, 60.0  # an idle phone sends ~1.5 MPDUs/s, many lost under canopy
MAX_GUIDE_S = 240.0  # not located after this long: lost (reported not located), the survey resumes
COAST_SPEED_MS, COAST_S = 1.0, 10.0  # a silent spell: on along the last bearing, slowly, for at most 10 s
ORBIT_RADIUS_M, ORBIT_SPEED_MS, ORBIT_LAPS = 12.0, 2.0, 1.0  # circle the mean before locating (0: hover)
STABLE_M, STABLE_S = 3.0, 10.0  # located only when the mean held within STABLE_M over STABLE_S (0: no check)
MAX_MISFIT = 6.0  # located only when the packets agree with the mean (misfit at most this); a target lost with
# a larger misfit starts a fresh track. Chosen by design/mission_study.py choose-misfit on both trials' training
# seeds (guided large area 105..109, forest 100..119; candidates off / 6 / 3 / 1.5)
MAX_ORBIT_LAPS = 2.0  # circled the mean this many times without locating it: lost (the survey resumes). Chosen by
# design/mission_study.py choose-laps on the same training seeds (candidates off / 3 / 2); it answers a phone circled
# for 240 s on ArduPilot SITL
FRESH_S = HOLD_AFTER_S  # a target enters guidance only with a belief this recent
REQUEUE_AFTER_S = 20.0  # a lost target may be approached again after this long (with a fresh belief)


def survey(sc, spacing_m: float):
    """(SurveyPlan, mission items without takeoff/RTL) of the scenario's search rectangle around its centre.

    Home is the first survey waypoint (the vehicle takes off there in GUIDED, then flies the items in AUTO)."""
    from wi2sar.flight.exports import mission_items
    from wi2sar.flight.planner import survey_plan

    plan = survey_plan(sc.area.center_lat_deg, sc.area.center_lon_deg, width_m=sc.area.width_m,
                       height_m=sc.area.height_m, spacing_m=spacing_m, alt_m=sc.drone.alt_m,
                       speed_ms=sc.drone.speed_ms, sweep_deg=sc.search.sweep_deg)
    lat0, lon0, _ = plan.waypoints_lla[0]
    plan = dataclasses.replace(plan, home_lat_deg=float(lat0), home_lon_deg=float(lon0))
    return plan, mission_items(plan, takeoff=False, rtl=False)


def guidance_params(sc) -> GuidanceParams:
    q = sc.search
    return GuidanceParams(cruise_speed_ms=q.guided_speed_ms, final_alt_m=q.final_alt_m,
                          max_alt_m=max(120.0, sc.drone.alt_m + 1.0), descend_dist_m=DESCEND_DIST_M,
                          trust_radius_m=TRUST_RADIUS_M, locate_radius_m=LOCATE_RADIUS_M, stop_dist_m=STOP_DIST_M,
                          min_packets=MIN_PACKETS, min_quality=MIN_QUALITY, hold_after_s=HOLD_AFTER_S,
                          lost_after_s=LOST_AFTER_S, max_guide_s=MAX_GUIDE_S, coast_speed_ms=COAST_SPEED_MS,
                          coast_s=COAST_S, coast_alt_m=sc.drone.alt_m, orbit_radius_m=ORBIT_RADIUS_M,
                          orbit_speed_ms=ORBIT_SPEED_MS, orbit_laps=ORBIT_LAPS, stable_m=STABLE_M, stable_s=STABLE_S,
                          max_misfit=MAX_MISFIT, max_orbit_laps=MAX_ORBIT_LAPS)


def may_approach(t_s: float, belief, lost_until_s: float, located: bool) -> bool:
    """Queue a target for guidance: not located, not in its post-loss pause, and a belief at most ``FRESH_S``
    old (an older one only hovers -- the survey leg flies on toward the phone instead)."""
    return not located and t_s >= lost_until_s and belief is not None and t_s - belief.t_s <= FRESH_S


def restart_if_contradicted(estimation, target: bytes, params: GuidanceParams) -> float | None:
    """A target just lost: if its packets contradicted the posterior (misfit above ``params.max_misfit``), drop its
    track so the next approach starts from fresh packets; returns that misfit, or None when the track is kept."""
    m = estimation.misfit(target)
    if math.isfinite(m) and m > params.max_misfit:
        estimation.forget(target)
        return m
    return None


def resume_item(reported_seq: int, first_wp_seq: int) -> int:
    """The mission item an interrupted survey resumes at: the one it was flying to (MISSION_CURRENT; ArduPilot
    itself resumes there on re-entering AUTO), never before the first survey waypoint."""
    return max(int(reported_seq), first_wp_seq)


def vehicle_state(t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray, ground_down_m: float) -> VehicleState:
    """Guidance works in height above the ground: z = -(height above the terrain)."""
    return VehicleState(float(t_s), (float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2] - ground_down_m)),
                        tuple(float(x) for x in vel_ned))


def survey_complete(tel, since_s: float, last_seq: int) -> bool:
    """The autopilot reports the AUTO mission done (ArduPilot's 'Mission complete', or the last item reached)."""
    if any(ts >= since_s and "Mission complete" in txt for ts, _, txt in tel.statustexts[-10:]):
        return True
    return tel.mode == "AUTO" and tel.mission_seq > last_seq


class MissionGuide:
    """The explore / guide / stop state machine of one mission, deciding once per ``decide_s`` (:meth:`decide`).

    It reads the vehicle's report and telemetry (``vehicle``: :class:`wi2sar.mission.vehicles.MavVehicle`), the
    beliefs (``estimation``) and the mission's tracks, commands the vehicle, and writes every decision through the
    recorder. ``items`` / ``first_wp_seq``: the uploaded survey and the mission item of its first waypoint."""

    def __init__(self, sc, vehicle, estimation, tracks: dict, recorder, items, first_wp_seq: int,
                 ground_down_m: float, t0_auto_s: float):
        from wi2sar.flight.guidance import GuidanceState, TargetQueue

        self.sc, self.veh, self.est, self.tracks, self.rec = sc, vehicle, estimation, tracks, recorder
        self.items, self.first_wp_seq, self.ground = items, first_wp_seq, ground_down_m
        self.params = guidance_params(sc)
        self.phase, self.target, self.gstate = "explore", None, GuidanceState.initial()
        self.queue = TargetQueue()
        self.resume_seq, self.last_fed = first_wp_seq, -math.inf
        self.auto_since = t0_auto_s
        self.track_xy: list[tuple[float, float, float, float]] = []  # t, n, e, alt

    def decide(self, t_s: float, rep) -> str | None:
        """One decision at mission time ``t_s`` from the report ``rep``; returns why the mission ends, if it does."""
        from wi2sar.flight.guidance import GuidanceState
        from wi2sar.flight.link import LinkError
        from wi2sar.runtime.frame import mac_bytes, mac_str

        veh, pos, tel = self.veh, rep.pos_ned, self.veh.link.telemetry
        self.track_xy.append((t_s, float(pos[0]), float(pos[1]), float(-pos[2])))
        max_targets = self.sc.search.max_targets
        if self.sc.search.guided and max_targets != -1:
            for m, tr in self.tracks.items():
                if may_approach(t_s, self.est.belief(m), tr.lost_until_s, tr.located_s is not None):
                    self.queue.add(mac_str(m), tr.proven_s)
        if self.phase == "explore":
            last = len(self.items) - 1
            if survey_complete(tel, self.auto_since, last) or veh.survey_done(last, self.auto_since):
                self.rec.event("phase", t_s, phase="plan complete")
                return "plan complete"
            nxt = self.queue.active
            if nxt is None and tel.mode == "GUIDED" and veh.link.may_command:  # a failed resume: retry
                self._resume(t_s, log=False)
            if nxt is not None:
                try:  # interrupt the survey: GUIDED stops at the stopping point
                    seq_now = int(tel.mission_seq)
                    veh.link.set_mode("GUIDED")
                    self.resume_seq = resume_item(seq_now, self.first_wp_seq)
                    self.phase, self.target, self.gstate, self.last_fed = ("guide", mac_bytes(nxt),
                                                                          GuidanceState.initial(), -math.inf)
                    self.rec.event("phase", t_s, phase="guide", target=nxt, resume_seq=self.resume_seq)
                except LinkError as exc:
                    self.rec.event("fault", t_s, what=f"GUIDED refused ({exc}); survey continues")
            if self.phase == "explore":
                for m, tr in self.tracks.items():
                    b = self.est.belief(m)
                    if b is not None and tr.located_s is None and t_s - b.t_s < 1.0:
                        tr.estimates.append((t_s, float(pos[0]), float(pos[1]), b.bearing_rad, b.depression_rad,
                                             b.quality))
                self.rec.decision(t_s, phase="explore", target=None, pos_ned=np.round(pos, 3).tolist(), kind="auto",
                                  vel_ned_ms=[0.0, 0.0, 0.0], target_ned_m=None,
                                  reason=f"survey item {tel.mission_seq}", wp=int(tel.mission_seq))
                return None
        return self._guide(t_s, rep)

    def _guide(self, t_s: float, rep) -> str | None:
        from wi2sar.flight.guidance import GuidanceState, guidance_step
        from wi2sar.runtime.frame import mac_bytes, mac_str

        veh, pos, target = self.veh, rep.pos_ned, self.target
        b = self.est.belief(target)
        fresh = b is not None and b.t_s > self.last_fed
        if fresh:
            self.last_fed = b.t_s
            self.tracks[target].estimates.append((t_s, float(pos[0]), float(pos[1]), b.bearing_rad,
                                                  b.depression_rad, b.quality))
        vs = vehicle_state(t_s, pos, rep.vel_ned, self.ground)
        self.gstate, cmd = guidance_step(self.gstate, b if fresh else None, vs, self.params)
        tm = cmd.target_ned_m
        self.rec.decision(
            t_s, phase="guide", target=mac_str(target), pos_ned=np.round(pos, 3).tolist(),
            vel_rep=np.round(rep.vel_ned, 3).tolist(), est_t_s=b.t_s if fresh else None,
            est=[round(math.degrees(b.bearing_rad), 2), round(math.degrees(b.depression_rad), 2),
                 round(b.quality, 4)] if fresh else None,
            mean_ne=[round(x, 2) for x in b.mean_ne] if fresh else None,
            radius90_m=round(b.radius90_m, 2) if fresh else None, packets=b.packets if fresh else None,
            misfit=round(self.est.misfit(target), 3) if fresh and math.isfinite(self.est.misfit(target)) else None,
            kind=cmd.kind, vel_ned_ms=list(cmd.vel_ned_ms), yaw_rad=cmd.yaw_rad,
            target_ned_m=None if tm is None else [tm[0], tm[1], self.ground], reason=cmd.reason, wp=self.resume_seq)
        if cmd.kind in ("velocity", "hold"):
            veh.velocity(np.array(cmd.vel_ned_ms), cmd.yaw_rad)
            return None
        tr = self.tracks[target]
        veh.velocity(np.zeros(3))
        if cmd.kind == "located":
            self._located(t_s, tr, cmd)
        else:  # lost: back to exploration; queued again after REQUEUE_AFTER_S (with a fresh belief)
            tr.lost_until_s = t_s + REQUEUE_AFTER_S  # its evidence stays: the posterior is kept ...
            m = restart_if_contradicted(self.est, target, self.params)  # ... unless the packets contradicted it
            if m is not None:
                self.rec.event("restart", t_s, mac=mac_str(target),
                               what=f"the packets contradicted the posterior (misfit {m:.2f} > "
                                    f"{self.params.max_misfit:g}): its track starts over")
            self.queue.done(mac_str(target), False, t_s=t_s, reason=cmd.reason)
            self.rec.event("phase", t_s, phase="explore", why=f"target {mac_str(target)} lost: {cmd.reason}")
        n_loc = sum(1 for x in self.tracks.values() if x.located_s is not None)
        if self.sc.search.max_targets and n_loc >= self.sc.search.max_targets:
            return f"{n_loc} target(s) located"
        nxt = self.queue.active
        if nxt is not None:  # the next queued target, still in GUIDED
            self.target, self.gstate, self.last_fed = mac_bytes(nxt), GuidanceState.initial(), -math.inf
            self.rec.event("phase", t_s, phase="guide", target=nxt, resume_seq=self.resume_seq)
        else:  # resume the survey where it was interrupted
            self.phase, self.target = "explore", None
            self._resume(t_s, log=True)
        return None

    def _located(self, t_s: float, tr, cmd) -> None:
        from wi2sar.runtime.frame import mac_str

        tm = cmd.target_ned_m
        tr.located_s, tr.uncertainty_m = t_s, cmd.uncertainty_m
        tr.located_ned = (tm[0], tm[1], self.ground)
        cov = self.est.covariance(tr.mac)
        tr.cov_ne = None if cov is None else np.round(cov, 3).tolist()
        center = self.veh.center
        lat, lon, _ = center.from_ned(tm[0], tm[1], 0.0)
        done = [(float(la), float(lo)) for la, lo, _ in (center.from_ned(x.located_ned[0], x.located_ned[1], 0.0)
                                                         for x in self.tracks.values() if x.located_ned is not None)]
        self.veh.report(float(lat), float(lon), float(cmd.uncertainty_m), len(done), done)
        self.queue.done(mac_str(tr.mac), True, t_s=t_s, lat_deg=float(lat), lon_deg=float(lon))
        self.rec.event("located", t_s, mac=mac_str(tr.mac), lat_deg=float(lat), lon_deg=float(lon),
                       radius90_m=cmd.uncertainty_m, cov_ne_m2=tr.cov_ne, reason=cmd.reason,
                       misfit=self.est.misfit(tr.mac))

    def _resume(self, t_s: float, log: bool) -> None:
        from wi2sar.flight.link import LinkError

        try:
            self.veh.resume_survey(self.resume_seq)
            self.auto_since = self.veh.now()
            if log:
                self.rec.event("phase", t_s, phase="explore", resume_seq=self.resume_seq)
        except LinkError as exc:
            self.rec.event("fault", t_s, what=f"AUTO refused on resume ({exc}); retrying")


__all__ = ["MissionGuide", "survey", "guidance_params", "vehicle_state", "survey_complete", "may_approach",
           "resume_item", "restart_if_contradicted", "REQUEUE_AFTER_S", "MAX_MISFIT"]
