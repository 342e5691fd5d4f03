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


def draw_packets_for(world: RadioWorld, n_packets: int) -> ch.PacketDraws:
    """A world's receiver randomness for ``n_packets`` packets (its Rician factors, antennas and NICs)."""
    return ch.draw_packets(world.rng, world._k_values, world.layout.n, world._n_chains, n_packets,
                           world.sc.radio.chain_drop)


def nic_mac(k: int) -> bytes:
    """BSSID of the k-th NIC's AP (locally administered, stable)."""
    return bytes([0x02, 0x57, 0x32, 0x53, 0x41, 0x10 + k])


class RadioWorld:
    def __init__(self, scenario: Scenario, layout, seed: int = 0, beam: ch.Beam | None = None,
                 params: ch.ChannelParams = ch.DEFAULT_PARAMS, template=None, offsets_db=None):
        """``beam``: the world's lens as given; else built from ``template`` (None: the analytic beam) with this
        world's own smooth beam errors (``[radio] beam_error_db``, seeded) and the array's ``offsets_db`` (N,)
        (the calibrated per-antenna offsets of the hardware, e.g. the noise model's; default none)."""
        self.sc = scenario
        self.layout = layout
        self.params = params
        self.rng = np.random.default_rng(seed)
        r = scenario.radio
        self.beam = beam or ch.Beam(layout.look_dirs(), template, params, offsets_db=offsets_db,
                                    error_db=r.beam_error_db if template is not None else 0.0,
                                    error_corr_deg=r.beam_error_corr_deg, error_seed=int(seed))
        self.mount = scenario.drone.built_mount_rotation(seed)  # lens -> body, as built (not as configured)
        self.groups = nic_groups(layout)
        self.nic_ids = list(self.groups)
        self.bssids = {nic: nic_mac(k) for k, nic in enumerate(self.nic_ids)}
        self.freq_mhz = int(round(scenario.radio.freq_hz / 1e6))
        self.pose = Pose(np.zeros(3), np.eye(3))
        self.emit_beacons = True
        self.block = 8  # packets drawn at once per station due to transmit in a step (4x when one runs out)
        self.pool_packets = 2048  # receiver randomness drawn at once (packets)
        self._link: tuple | None = None
        self._blocks: list | None = None
        self._pool: ch.PacketDraws | None = None
        self._pool_next = 0
        self.faulty_nics = any(f.kind == "nic-silent" for f in scenario.faults)
        self.out: list[Capture] = []
        self._held: list[Capture] = []  # captures whose time is past the step that made them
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
        self._index_stations()

    def _index_stations(self) -> None:
        """Arrays of the stations (S,) and of the NIC/chain map (G, C) for the vectorized channel."""
        for k, st in enumerate(self.stations):
            st._k = k
        r = self.sc.radio
        self._pos_ned = np.array([st.pos_ned for st in self.stations], float).reshape(-1, 3)
        self._tx_dbm = np.array([st.tx_power_dbm for st in self.stations], float)
        self._canopy_m = np.array([st.canopy_m for st in self.stations], float)
        k_db = [r.rician_k_db if c <= 0 else r.foliage_k_db for c in self._canopy_m]
        self._k_values = sorted(set(k_db))
        self._k_index = np.array([self._k_values.index(k) for k in k_db], int)
        self._pool = None
        f0 = self.shadow[0] if self.shadow else ch.ShadowField(np.random.default_rng(0), 0.0, 1.0, 1.0)
        self._shadow_grid = np.stack([f.grid for f in self.shadow]) if self.shadow else np.zeros((0, 3, 3))
        self._shadow_origin, self._shadow_cell = f0.origin_m, f0.cell_m
        groups = list(self.groups.values())
        c = max(len(g) for g in groups)
        self._chain_idx = np.array([g + [g[0]] * (c - len(g)) for g in groups], int)  # (G, C), padded
        self._n_chains = np.array([len(g) for g in groups], int)
        self._n_chains_list = self._n_chains.tolist()
        self._bssid_list = [self.bssids[n] for n in self.nic_ids]
        self._tail_size = 1 + 2 * c  # signal fields of the widest NIC; NIC j uses its first 1 + 2 n_j
        self._rt = [(*F.radiotap_prefix(n), 1 + 2 * n) for n in self._n_chains_list]
        self._rt_echo = (*F.radiotap_prefix(0), 0)
        self._beacons_ahead: dict[int, list] = {}  # beacon index -> its echoes per NIC, made ahead (prepare)
        self._next_beacon = 0  # the first beacon index no step has emitted yet
        self._due = [True] * len(self.stations)
        self._chan_flags = F.channel_flags(self.freq_mhz)
        self._arange = np.arange(max(self.pool_packets, 4 * self.block * max(len(self.stations), 1)))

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
    def _links(self) -> tuple[np.ndarray, list[float], list[int]]:
        """Per-antenna large-scale RSS (S, N) of every station at the drone (no fading), its best antenna (S,)
        and the NIC that hears each station best (S,): one vectorized evaluation per step (the pose is constant
        within a step)."""
        if self._link is None:
            pos = self.pose.pos_ned
            shadow = ch.shadow_db(self._shadow_grid, self._shadow_origin, self._shadow_cell, pos[0], pos[1])
            lens_to_ned = np.asarray(self.pose.rotation, float) @ self.mount
            base = ch.link_budget_dbm(self._tx_dbm, self._pos_ned - pos, lens_to_ned, self.sc.radio.freq_hz,
                                      self._canopy_m, shadow, self.beam, self.gain_error_db, self.params)
            per_nic = base[:, self._chain_idx].max(axis=-1)  # (S, G); padding repeats a chain of the NIC
            self._link = (base, base.max(axis=1).tolist(), per_nic.argmax(axis=1).tolist())
        return self._link

    def _attempt(self, k: int) -> tuple[list, bytes, list, int]:
        """The next packet outcome of station k in this step, as (decoded flags, radiotap signal tails,
        capture time offsets, offset o): NIC j's entries are decoded[o + j], tails[(o + j) * L:][:L_j],
        t_off[o + j]. Outcomes are computed at the step's first packet for a block of packets of every
        station due to transmit (fading and receiver draws are i.i.d. per packet given the step's link
        budget), and again for a station whose block runs out."""
        blocks = self._blocks
        if blocks is None:
            due = [k for k, d in enumerate(self._due) if d]
            blocks = self._blocks = [None] * len(self.stations)
            for i, blk in zip(due, self._receive(due, self.block), strict=True):
                blocks[i] = blk
        blk = blocks[k]
        if blk is None or blk[4] >= blk[5]:
            blk = blocks[k] = self._receive([k], 4 * self.block)[0]
        m = blk[4]
        blk[4] = m + 1
        return blk[0], blk[1], blk[2], blk[3] + m * len(self.nic_ids)

    def _receive(self, ks: list[int], m: int) -> list[list]:
        """Receiver outcomes of m packets of each station in ks: per station [decoded (flat list), signal
        tails (bytes), t_off_s (flat list), first offset, next packet, m], flat over (n, m, G) in C order."""
        n = len(ks)
        rows = n * m
        pool, c = self._pool, self._pool_next
        if pool is None or c + rows > pool.t_off_s.shape[0]:
            pool, c = draw_packets_for(self, max(self.pool_packets, rows)), 0
            self._pool = pool
        self._pool_next = c + rows
        sl = slice(c, c + rows)
        fade = pool.fade_db[self._k_index[ks][:, None], c + self._arange[:rows].reshape(n, m)]  # (n, m, N)
        g = len(self.nic_ids)
        r = self.sc.radio
        dec, q = ch.receive(self._links()[0][ks][:, None, :] + fade, self._chain_idx,
                            pool.decode_logit[sl].reshape(n, m, g), pool.drop[sl].reshape(n, m, g, -1),
                            r.sensitivity_dbm, self.params.per_width_db, r.noise_floor_dbm, r.quant_db)
        dec, toff = dec.ravel().tolist(), pool.t_off_s[sl].ravel().tolist()
        tails = F.signal_tails(q).tobytes()
        return [[dec, tails, toff, i * m * g, 0, m] for i in range(n)]

    def antenna_rss_dbm(self, st: Station) -> np.ndarray:
        """One packet's true per-antenna RSS (N,) dBm, with Rician fading."""
        base = self._links()[0][st._k]
        k_db = self.sc.radio.rician_k_db if st.canopy_m <= 0 else self.sc.radio.foliage_k_db
        return base + ch.rician_db(self.rng, k_db, base.shape)

    def uplink(self, st: Station, t_s: float, mpdu, ack: bool = True) -> bool:
        """Transmit one MPDU from ``st`` (bytes, or a zero-argument maker called only if a NIC captures it):
        every NIC may capture it; returns whether the serving AP decoded it (and ``ack``)."""
        self.counters["tx"] += 1
        decoded, tails, toff, o = self._attempt(st._k)
        served = False
        serving = st.bssid if st.state == "connected" else None
        data = None
        size = self._tail_size
        for j, nic in enumerate(self.nic_ids):
            if not decoded[o + j]:
                continue
            if self.faulty_nics and self._nic_silent(nic, t_s):
                self.counters["silent_nic_drops"] += 1
                continue
            if data is None:
                data = mpdu() if callable(mpdu) else mpdu
            t = round((t_s + toff[o + j]) * 1e9) / 1e9  # a NIC's clock: nanoseconds (what OUT/nic/*.pcapng holds)
            head, pre, n = self._rt[j]
            self.counters["captured"] += 1
            self.out.append(Capture(nic, t, head + pre.pack(int(t * 1e6), 0x10, self.freq_mhz, self._chan_flags)
                                    + tails[(o + j) * size:(o + j) * size + n] + data))
            if serving is None or serving == self._bssid_list[j]:
                served = True
        return served and ack

    def downlink_ok(self, st: Station, t_s: float) -> bool:
        """Does the station hear the drone's APs (beacons/probe responses) now? Reciprocal link budget."""
        best = self._links()[1][st._k] - st.tx_power_dbm + self.sc.drone.ap_tx_power_dbm
        x = (best - (self.sc.radio.sensitivity_dbm + 2.0)) / self.params.per_width_db
        return self.rng.random() < 1.0 / (1.0 + math.exp(-min(max(x, -60.0), 60.0)))

    def serving_bssid(self, st: Station, t_s: float) -> bytes:
        """The station joins the AP it hears best (the NIC whose chains receive it strongest)."""
        return self._bssid_list[self._links()[2][st._k]]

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
        self.out.append(Capture(nic, round(t_s * 1e9) / 1e9, data))

    BEACON_PERIOD_S = 0.1024

    def _beacon_echoes(self, k: int) -> list:
        """Beacon k's echo on each NIC, (t_s, bytes), or None where the NIC is silent then."""
        ssid = self.sc.networks[0].ssid
        head, pre, _ = self._rt_echo
        out = []
        for j, nic in enumerate(self.nic_ids):
            t = k * self.BEACON_PERIOD_S + 1e-4 * j
            if self.faulty_nics and self._nic_silent(nic, t):
                out.append(None)
                continue
            out.append((t, head + pre.pack(int(t * 1e6), 0x10, self.freq_mhz, self._chan_flags)
                        + F.beacon(self._bssid_list[j], ssid, k & 0xFFF, self.sc.radio.channel)))
        return out

    def _beacons(self, t0: float, t1: float) -> None:
        """Each NIC's monitor sees its own AP's beacons every 102.4 ms (echoes, no signal): NIC heartbeat."""
        period = self.BEACON_PERIOD_S
        k0, k1 = int(np.ceil(t0 / period)), int(np.ceil(t1 / period))
        ahead = self._beacons_ahead
        echoes = [ahead.pop(k, None) or self._beacon_echoes(k) for k in range(k0, k1)]
        for j, nic in enumerate(self.nic_ids):
            for per_nic in echoes:
                e = per_nic[j]
                if e is not None:
                    self._emit(nic, e[0], e[1])
        self._next_beacon = k1
        for k in [k for k in ahead if k < k1]:  # made for steps that went another way (a jump in time)
            del ahead[k]

    def prepare(self, n: int = 8) -> None:
        """Make the echoes of the next ``n`` beacons now (they need no pose): for a caller with idle time (the
        world's process while the mission decides); the steps then emit the same frames."""
        for k in range(self._next_beacon, self._next_beacon + n):
            if k not in self._beacons_ahead:
                self._beacons_ahead[k] = self._beacon_echoes(k)

    # -- the clock ---------------------------------------------------------------------------------------
    def step(self, t0_s: float, t1_s: float, pose: Pose) -> list[Capture]:
        """Advance every station over [t0, t1) with the drone at ``pose``: the captures with t0 <= t < t1, sorted
        by time. A frame a station sends in this step may land after t1 (a handshake's later messages, a second
        probe, capture offsets): it is held and delivered by the step that holds its time, as a NIC would."""
        self.pose = pose
        held = [c for c in self._held if c.t_s < t1_s]
        self._held = [c for c in self._held if c.t_s >= t1_s]
        self.out = held
        self._link, self._blocks = None, None
        if len(self.stations) != len(self._tx_dbm):
            self._index_stations()
        self._due = [st.due(t1_s) for st in self.stations]
        for st in self.stations:
            st.advance(t0_s, t1_s, self)
        self._inject_malformed(t0_s, t1_s)
        if self.emit_beacons:
            self._beacons(t0_s, t1_s)
        self.out.sort(key=lambda c: c.t_s)
        if self.out and self.out[-1].t_s >= t1_s:
            k = next(i for i, c in enumerate(self.out) if c.t_s >= t1_s)
            self._held += self.out[k:]
            self.out = self.out[:k]
        return self.out

    def truth(self) -> list[dict]:
        return [{"name": s.name, "mac": F.mac_str(s.mac), "victim": s.victim, "pos_ned": s.pos_ned.tolist(),
                 "events": list(s.events)} for s in self.stations]


__all__ = ["RadioWorld", "Pose", "Capture", "nic_groups", "nic_mac"]
