"""The radio world of a scenario: stations, channel and the drone's NICs, stepped on a virtual clock.

``RadioWorld(scenario, layout, seed).step(t0_s, t1_s, pose) -> list[Capture]`` runs every station's actions
due in [t0, t1) with the drone at ``pose`` and returns what each NIC's monitor interface captured: radiotap
+ 802.11 bytes with the per-chain RSS of the chains wired to that NIC (``layout.nics``/``chains``), the AP's
own EAPOL transmissions as signal-less echoes, and injected faults (silent NIC, malformed bursts).
Truth (positions, MACs, association events) is exposed for scoring, never used by the mission's decisions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from wi2sar.sim import channel as ch
from wi2sar.sim import frames as F
from wi2sar.sim.devices import Station, random_mac
from wi2sar.sim.scenario import Scenario

PLACEMENT_LOSS_DB = {"held": 0.0, "pocket": 6.0, "bag": 4.0, "ground": 3.0}  # body/bag/ground absorption


class Pose(NamedTuple):
    """Drone pose: position NED (3,) metres from home; R (3, 3) body(FRD)->NED rotation."""

    pos_ned: np.ndarray
    rotation: np.ndarray


class Capture(NamedTuple):
    nic: str
    t_s: float
    data: bytes  # radiotap + 802.11 (+FCS), exactly what a monitor socket returns


def nic_groups(layout) -> dict[str, list[int]]:
    """NIC id -> antenna indices ordered by chain (radiotap antenna index = chain - 1)."""
    if not layout.nics:
        raise ValueError(f"layout {layout.name!r} has no NIC/chain map (tags TR<nic>_<chain>)")
    groups: dict[str, list[tuple[int, int]]] = {}
    for i, (nic, chain) in enumerate(zip(layout.nics, layout.chains, strict=True)):
        groups.setdefault(nic, []).append((chain, i))
    return {k: [i for _, i in sorted(v)] for k, v in groups.items()}


def nic_mac(k: int) -> bytes:
    """BSSID of the k-th NIC's AP (locally administered, stable)."""
    return bytes([0x02, 0x57, 0x32, 0x53, 0x41, 0x10 + k])


class RadioWorld:
    def __init__(self, scenario: Scenario, layout, seed: int = 0, beam: ch.Beam | None = None,
                 params: ch.ChannelParams = ch.DEFAULT_PARAMS):
        self.sc = scenario
        self.layout = layout
        self.params = params
        self.rng = np.random.default_rng(seed)
        self.beam = beam or ch.Beam(layout.look_dirs(), None, params)
        self.groups = nic_groups(layout)
        self.nic_ids = list(self.groups)
        self.bssids = {nic: nic_mac(k) for k, nic in enumerate(self.nic_ids)}
        self.freq_mhz = int(round(scenario.radio.freq_hz / 1e6))
        self.pose = Pose(np.zeros(3), np.eye(3))
        self.emit_beacons = True
        self._cache: dict = {}
        self.faulty_nics = any(f.kind == "nic-silent" for f in scenario.faults)
        self.out: list[Capture] = []
        self.counters = {"tx": 0, "captured": 0, "malformed_injected": 0, "silent_nic_drops": 0}
        half = max(scenario.area.width_m, scenario.area.height_m) / 2 + 100
        self.gain_error_db = self.rng.normal(0.0, scenario.radio.antenna_gain_error_db, size=layout.n)
        self.stations: list[Station] = []
        self.shadow = []
        for v in scenario.victims:
            net = scenario.network(v.network)
            mac = F.mac_bytes(v.mac) if v.mac else random_mac(self.rng)
            silent = [(v.stop_at_s, float("inf"))] if v.stop_at_s >= 0 else []
            silent += [(f.start_s, f.start_s + f.duration_s) for f in scenario.faults
                       if f.kind == "victim-silent" and (f.victim in ("", v.name))]
            self._add(Station(v.name, mac, self._pos(v.east_m, v.north_m, v.height_m),
                              v.tx_power_dbm - PLACEMENT_LOSS_DB.get(v.placement, 0.0),
                              v.power_mode, net.ssid, net.passphrase, self._canopy(v.east_m, v.north_m),
                              silent, True, np.random.default_rng(self.rng.integers(2**63))), half)
        for b in scenario.bystanders:
            for k in range(b.count):
                e = b.east_m + (self.rng.normal(0, 5) if b.count > 1 else 0)
                n = b.north_m + (self.rng.normal(0, 5) if b.count > 1 else 0)
                self._add(Station(f"{b.name}-{k}", random_mac(self.rng), self._pos(e, n, b.height_m),
                                  b.tx_power_dbm, b.power_mode, b.ssid, None, self._canopy(e, n), [], False,
                                  np.random.default_rng(self.rng.integers(2**63))), half)

    # -- construction helpers ----------------------------------------------------------------------------
    def _pos(self, east_m: float, north_m: float, height_m: float) -> np.ndarray:
        return np.array([north_m, east_m, -(self.sc.area.terrain_height_m + height_m)], float)

    def _canopy(self, east_m: float, north_m: float) -> float:
        for g in self.sc.vegetation:
            x0, y0, x1, y1 = g.rect_m
            if x0 <= east_m <= x1 and y0 <= north_m <= y1 and g.kind != "open":
                return g.canopy_height_m
        return 0.0

    def _add(self, st: Station, half: float) -> None:
        self.stations.append(st)
        r = self.sc.radio
        self.shadow.append(ch.ShadowField(self.rng, r.shadowing_sigma_db, r.shadowing_corr_m, half))

    # -- the channel -------------------------------------------------------------------------------------
    def _link_db(self, st: Station) -> tuple[np.ndarray, float]:
        """Per-antenna large-scale RSS (N,) at the drone (no fading) and the slant distance (cached per step:
        the pose is constant within a step)."""
        k = self.stations.index(st) if not hasattr(st, "_k") else st._k
        hit = self._cache.get(k)
        if hit is not None:
            return hit
        rel = st.pos_ned - self.pose.pos_ned
        dist = float(np.linalg.norm(rel))
        u_world = rel / max(dist, 1e-6)
        u_body = self.pose.rotation.T @ u_world
        rss = ch.mean_rss_dbm(st.tx_power_dbm, rel, self.sc.radio.freq_hz, st.canopy_m, self.params)
        rss = rss + self.shadow[k](self.pose.pos_ned[0], self.pose.pos_ned[1])
        out = (rss + self.beam.gains_db(u_body[None])[0] + self.gain_error_db, dist)
        self._cache[k] = out
        return out

    def antenna_rss_dbm(self, st: Station) -> np.ndarray:
        """One packet's true per-antenna RSS (N,) dBm, with Rician fading."""
        base, _ = self._link_db(st)
        k_db = self.sc.radio.rician_k_db if st.canopy_m <= 0 else self.sc.radio.foliage_k_db
        return base + ch.rician_db(self.rng, k_db, base.shape)

    def uplink(self, st: Station, t_s: float, mpdu: bytes, ack: bool = True) -> bool:
        """Transmit one MPDU from ``st``: every NIC may capture it; returns whether the serving AP decoded it."""
        self.counters["tx"] += 1
        r = self.sc.radio
        sens, width, floor, quant = r.sensitivity_dbm, self.params.per_width_db, r.noise_floor_dbm, r.quant_db
        rss = self.antenna_rss_dbm(st).tolist()
        served = False
        serving = st.bssid if st.state == "connected" else None
        draws = self.rng.random(3 * len(self.groups)).tolist()
        for j, (nic, idx) in enumerate(self.groups.items()):
            chains = [rss[i] for i in idx]
            x = (max(chains) - sens) / width
            if draws[3 * j] >= 1.0 / (1.0 + math.exp(-min(max(x, -60.0), 60.0))):
                continue
            if self.faulty_nics and self._nic_silent(nic, t_s):
                self.counters["silent_nic_drops"] += 1
                continue
            q = [ch.MISSING_DBM if c < floor else int(min(max(round(c / quant) * quant, -127), 0)) for c in chains]
            if draws[3 * j + 1] < 0.15:  # iwlwifi sometimes reports only one chain
                q[int(draws[3 * j + 2] * len(q))] = ch.MISSING_DBM
            t = t_s + 0.0001 + 0.0019 * draws[3 * j + 2]
            self._emit(nic, t, F.radiotap(int(t * 1e6), self.freq_mhz, q) + mpdu)
            if serving is None or serving == self.bssids[nic]:
                served = True
        return served and ack

    def downlink_ok(self, st: Station, t_s: float) -> bool:
        """Does the station hear the drone's APs (beacons/probe responses) now? Reciprocal link budget."""
        base, _ = self._link_db(st)
        best = float(np.max(base)) - st.tx_power_dbm + self.sc.drone.ap_tx_power_dbm
        return bool(self.rng.random() < ch.decode_prob(best, self.sc.radio.sensitivity_dbm + 2.0,
                                                       self.params.per_width_db))

    def serving_bssid(self, st: Station, t_s: float) -> bytes:
        """The station joins the AP it hears best (the NIC whose chains receive it strongest)."""
        base, _ = self._link_db(st)
        best = max(self.groups, key=lambda n: float(np.max(base[self.groups[n]])))
        return self.bssids[best]

    def ap_echo(self, st: Station, t_s: float, bssid: bytes, payload: bytes) -> None:
        """An AP's own downlink EAPOL frame, seen on its NIC's monitor without signal fields."""
        nic = next(n for n, b in self.bssids.items() if b == bssid)
        if not self._nic_silent(nic, t_s):
            seq = int(self.rng.integers(4096))
            self._emit(nic, t_s, F.radiotap(int(t_s * 1e6), self.freq_mhz, [])
                       + F.data_frame(st.mac, bssid, seq, payload, from_ap=True))

    # -- faults ------------------------------------------------------------------------------------------
    def _nic_silent(self, nic: str, t_s: float) -> bool:
        for f in self.sc.faults:
            if f.kind == "nic-silent" and f.start_s <= t_s < f.start_s + f.duration_s:
                if f.nic in ("", nic) and (f.nic or nic == self.nic_ids[0]):
                    return True
        return False

    def _inject_malformed(self, t0: float, t1: float) -> None:
        for f in self.sc.faults:
            if f.kind == "malformed-burst" and t0 <= f.start_s < t1:
                for j in range(f.count):
                    nic = self.nic_ids[j % len(self.nic_ids)]
                    self._emit(nic, f.start_s + 1e-4 * j, F.malformed(self.rng, j % 4))
                    self.counters["malformed_injected"] += 1

    def _emit(self, nic: str, t_s: float, data: bytes) -> None:
        self.counters["captured"] += 1
        self.out.append(Capture(nic, t_s, data))

    def _beacons(self, t0: float, t1: float) -> None:
        """Each NIC's monitor sees its own AP's beacons every 102.4 ms (echoes, no signal): NIC heartbeat."""
        period = 0.1024
        k0, k1 = int(np.ceil(t0 / period)), int(np.ceil(t1 / period))
        ssid = self.sc.networks[0].ssid
        for j, nic in enumerate(self.nic_ids):
            for k in range(k0, k1):
                t = k * period + 1e-4 * j
                if self._nic_silent(nic, t):
                    continue
                self._emit(nic, t, F.radiotap(int(t * 1e6), self.freq_mhz, [])
                           + F.beacon(self.bssids[nic], ssid, k & 0xFFF, self.sc.radio.channel))

    # -- the clock ---------------------------------------------------------------------------------------
    def step(self, t0_s: float, t1_s: float, pose: Pose) -> list[Capture]:
        """Advance every station over [t0, t1) with the drone at ``pose``; captures sorted by time."""
        self.pose = pose
        self.out = []
        self._cache = {}
        for k, st in enumerate(self.stations):
            st._k = k
            st.advance(t0_s, t1_s, self)
        self._inject_malformed(t0_s, t1_s)
        if self.emit_beacons:
            self._beacons(t0_s, t1_s)
        self.out.sort(key=lambda c: c.t_s)
        return self.out

    def truth(self) -> list[dict]:
        return [{"name": s.name, "mac": F.mac_str(s.mac), "victim": s.victim, "pos_ned": s.pos_ned.tolist(),
                 "events": list(s.events)} for s in self.stations]


__all__ = ["RadioWorld", "Pose", "Capture", "nic_groups", "nic_mac"]
