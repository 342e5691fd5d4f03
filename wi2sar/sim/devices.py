"""Wi-Fi stations of the radio world: the victims' phones and bystanders, as event-driven state machines.

A victim's phone scans periodically (log-normal intervals around the paper's medians: 9 / 36 / 165 s for
active / idle / power-saving); when a scan's probe is answered by an AP with a network it knows, it
authenticates, associates and runs a real WPA2-PSK 4-way handshake (its M2 carries a MIC valid for the
network's passphrase), sends a post-association burst (DHCP/ARP/DNS-sized data), then idle uplink (QoS
null keep-alives and bursts). Beacon loss disconnects it; reconnection scans back off 1, 2, 4 ... s up to
the mode's interval. Every uplink MPDU is retried (retry flag, same sequence number) up to 7 times until the
serving AP decodes it. Bystanders probe and talk to their own, unknown networks; they never associate with
the drone and so are never targets.

Devices only decide *what* they send and *when*; :class:`~wi2sar.sim.world.RadioWorld` decides who hears it
(the ``radio`` argument: ``uplink(dev, t_s, mpdu, ack) -> bool`` with ``mpdu`` the bytes or a zero-argument
maker called only if a monitor captures the frame, and ``downlink_ok(dev, t_s)``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from wi2sar.sim import frames as F

SCAN_MEDIAN_S = {"active": 9.0, "idle": 36.0, "power-saving": 165.0}
UPLINK_RATE_HZ = {"active": 6.0, "idle": 1.5, "power-saving": 0.4}  # mean MPDUs/s when associated
BURST_PROB = {"active": 0.3, "idle": 0.15, "power-saving": 0.1}  # chance an uplink event is a burst
SCAN_SIGMA = 0.45  # log-normal spread of scan intervals
BEACON_LOSS_S = 6.0  # no beacon for this long -> disconnected
MAX_RETRIES = 7


def random_mac(rng: np.random.Generator) -> bytes:
    """A locally administered unicast MAC (the private addresses phones use)."""
    b = bytearray(rng.integers(0, 256, size=6, dtype=np.uint8).tobytes())
    b[0] = (b[0] & 0xFC) | 0x02
    return bytes(b)


@dataclass
class Station:
    """One device. ``pos_ned``: (3,) metres around home. ``ssid``/``passphrase``: the network it knows."""

    name: str
    mac: bytes
    pos_ned: np.ndarray
    tx_power_dbm: float
    power_mode: str
    ssid: str
    passphrase: str | None  # None for bystanders (their network is not ours)
    canopy_m: float = 0.0
    silent: list = field(default_factory=list)  # [(start_s, end_s)] windows without any transmission
    victim: bool = True
    rng: np.random.Generator = field(default_factory=np.random.default_rng)
    state: str = "scan"
    next_scan_s: float = 0.0
    next_tx_s: float = float("inf")
    last_beacon_s: float = 0.0
    backoff: int = 0
    seq: int = 0
    bssid: bytes = b""
    replay: int = 0
    events: list = field(default_factory=list)  # (t_s, what) for the log: associated, disconnected, ...
    own_bssid: bytes = b""
    random_bytes: ByteStream | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.random_bytes = ByteStream(self.rng)
        self.seq = int(self.rng.integers(0, 4096))
        self.next_scan_s = float(self.rng.uniform(0, SCAN_MEDIAN_S[self.power_mode]))
        if not self.victim:
            self.own_bssid = random_mac(self.rng)
            self.state = "own"
            self.next_tx_s = float(self.rng.exponential(1 / UPLINK_RATE_HZ[self.power_mode]))

    # -- timing ------------------------------------------------------------------------------------------
    def _scan_interval(self) -> float:
        return float(SCAN_MEDIAN_S[self.power_mode] * np.exp(SCAN_SIGMA * self.rng.standard_normal()))

    def due(self, t1_s: float) -> bool:
        """Is a scan or an uplink event scheduled before ``t1_s`` (the radio prepares for its packets)?"""
        return self.next_scan_s < t1_s or (self.state in ("connected", "own") and self.next_tx_s < t1_s)

    def is_silent(self, t_s: float) -> bool:
        return any(a <= t_s < b for a, b in self.silent)

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFF
        return self.seq

    def _send(self, radio, t_s: float, make) -> bool:
        """Send one MPDU (``make(seq, retry) -> bytes``) with retries; True when the serving AP decoded it.

        The MPDU is built only when a monitor captures it (``radio.uplink`` calls the zero-argument maker),
        once for the first transmission and once for all retransmissions (same MSDU, retry flag set)."""
        seq = self._next_seq()
        built: dict[bool, bytes] = {}

        def first() -> bytes:
            if False not in built:
                built[False] = make(seq, False)
            return built[False]

        def again() -> bytes:
            if True not in built:
                built[True] = make(seq, True)
            return built[True]

        for k in range(MAX_RETRIES + 1):
            if radio.uplink(self, t_s + k * 0.0012, again if k else first):
                return True
        return False

    # -- the state machine -------------------------------------------------------------------------------
    def advance(self, t0_s: float, t1_s: float, radio) -> None:
        """Run every action due in [t0_s, t1_s)."""
        if self.is_silent(t0_s):
            self.next_scan_s = max(self.next_scan_s, t1_s)
            if self.state == "connected":
                self.next_tx_s = max(self.next_tx_s, t1_s)
            return
        if self.state == "connected" and t0_s - self.last_beacon_s >= 1.0:
            if radio.downlink_ok(self, t0_s):
                self.last_beacon_s = t0_s
            elif t0_s - self.last_beacon_s > BEACON_LOSS_S:
                self.state, self.backoff = "scan", 1
                self.next_scan_s = t0_s + 1.0
                self.events.append((t0_s, "disconnected (beacon loss)"))
        while self.next_scan_s < t1_s:
            t = self.next_scan_s
            self._scan(t, radio)
            if self.state == "connected":
                break
        while self.state in ("connected", "own") and self.next_tx_s < t1_s:
            t = self.next_tx_s
            self._uplink_event(t, radio)
            self.next_tx_s = t + float(self.rng.exponential(1 / UPLINK_RATE_HZ[self.power_mode]))

    def _scan(self, t_s: float, radio) -> None:
        probe_sa = random_mac(self.rng)  # probing uses a fresh random address
        for k in range(2):
            seq = self._next_seq()
            radio.uplink(self, t_s + 0.02 * k, F.probe_request(probe_sa, self.ssid if k else "", seq), ack=False)
        if self.victim and self.state == "scan" and radio.downlink_ok(self, t_s):
            if self._associate(t_s + 0.05, radio):
                return
            self.backoff += 1
            self.next_scan_s = t_s + min(2.0 ** self.backoff, SCAN_MEDIAN_S[self.power_mode])
            return
        if self.victim and self.backoff and self.state == "scan":
            self.backoff += 1
            self.next_scan_s = t_s + min(2.0 ** self.backoff, SCAN_MEDIAN_S[self.power_mode])
        else:
            self.next_scan_s = t_s + self._scan_interval()

    def _associate(self, t_s: float, radio) -> bool:
        bssid = radio.serving_bssid(self, t_s)
        sa = self.mac
        if not self._send(radio, t_s, lambda s, r: F.auth_request(sa, bssid, s, r)):
            return False
        if not self._send(radio, t_s + 0.004, lambda s, r: F.assoc_request(sa, bssid, self.ssid, s, r)):
            return False
        anonce = self.rng.bytes(32)
        snonce = self.rng.bytes(32)
        self.replay += 2
        hs = F.handshake_frames(self.passphrase or "", self.ssid, bssid, sa, anonce, snonce, self.replay)
        radio.ap_echo(self, t_s + 0.010, bssid, F.LLC_EAPOL + hs["M1"])
        ok = self._send(radio, t_s + 0.014, lambda s, r: F.data_frame(sa, bssid, s, F.LLC_EAPOL + hs["M2"],
                                                                       retry=r))
        if not ok:
            self.events.append((t_s, "handshake failed (M2 lost)"))
            return False
        radio.ap_echo(self, t_s + 0.020, bssid, F.LLC_EAPOL + hs["M3"])
        if not self._send(radio, t_s + 0.024, lambda s, r: F.data_frame(sa, bssid, s, F.LLC_EAPOL + hs["M4"],
                                                                          retry=r)):
            self.events.append((t_s, "handshake failed (M4 lost)"))
            return False
        self.state, self.bssid, self.backoff = "connected", bssid, 0
        self.last_beacon_s = t_s
        self.events.append((t_s, f"associated with {F.mac_str(bssid)}"))
        for k in range(int(self.rng.integers(8, 20))):  # DHCP, ARP, DNS, connectivity check
            self._send(radio, t_s + 0.05 + 0.06 * k,
                       lambda s, r: F.data_frame(sa, bssid, s, _payload(self.random_bytes), retry=r))
        self.next_tx_s = t_s + 1.5
        self.next_scan_s = float("inf")
        return True

    def _uplink_event(self, t_s: float, radio) -> None:
        bssid = self.bssid if self.state == "connected" else self.own_bssid
        n = 1 + (int(self.rng.geometric(0.2)) if self.rng.random() < BURST_PROB[self.power_mode] else 0)
        for k in range(n):
            if self.rng.random() < 0.5 and n == 1:
                def make(s, r):
                    return F.data_frame(self.mac, bssid, s, b"", subtype=F.QOS_NULL, retry=r)
            else:
                def make(s, r):
                    return F.data_frame(self.mac, bssid, s, _payload(self.random_bytes), retry=r)
            if self.state == "own":  # a bystander's AP is elsewhere: our NICs only overhear it
                seq = self._next_seq()
                radio.uplink(self, t_s + 0.003 * k, lambda m=make, s=seq: m(s, False), ack=False)
            else:
                self._send(radio, t_s + 0.003 * k, make)


PAYLOAD_SIZES = (60, 90, 120, 200, 400)


class ByteStream:
    """Uniform random bytes from ``rng``, drawn 64 KiB at a time (one ``Generator.bytes`` call costs ~12 us
    whatever its size; payloads are 60..400 bytes)."""

    def __init__(self, rng: np.random.Generator, chunk: int = 1 << 16):
        self.rng, self.chunk = rng, chunk
        self.buf, self.at = b"", 0

    def take(self, n: int) -> bytes:
        if self.at + n > len(self.buf):
            self.buf, self.at = self.rng.bytes(max(self.chunk, n)), 0
        self.at += n
        return self.buf[self.at - n:self.at]

    def uniform(self) -> float:
        return float(self.rng.random())


def _payload(stream: ByteStream) -> bytes:
    """An encrypted-looking (CCMP-sized) MSDU: LLC/SNAP IPv4 + random bytes of a typical idle size."""
    n = PAYLOAD_SIZES[int(stream.uniform() * len(PAYLOAD_SIZES))]  # uniform choice of a size
    return F.LLC_IPV4 + struct.pack(">H", n) + stream.take(n)


__all__ = ["Station", "random_mac", "SCAN_MEDIAN_S", "UPLINK_RATE_HZ"]
