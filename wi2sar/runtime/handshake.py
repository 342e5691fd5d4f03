"""Offline WPA/WPA2-PSK 4-way-handshake verification: an M2 whose MIC checks with the PSK proves the station.

An M2 is paired with the ANonce of the same (AA, SPA) attempt: the M1 with the same replay counter (or the
M3 with counter + 1), falling back to every ANonce seen for the pair. A PMKID in M1 is reported but proves
only the AP side. Wired captures (SLL) carry no receiver address: the AP is then the M1's source.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from typing import NamedTuple

from wi2sar.runtime import wpa
from wi2sar.runtime.decode import decode
from wi2sar.runtime.eapol import EapolKey, parse_key
from wi2sar.runtime.frame import Frame, MalformedFrame, mac_str
from wi2sar.runtime.pcap import read_frames


class KeyObs(NamedTuple):
    """One observed EAPOL-Key frame: source and destination MAC (dst None on wired captures)."""

    t_s: float
    src: bytes | None
    dst: bytes | None
    key: EapolKey


class StationResult(NamedTuple):
    bssid: str | None
    sta: str | None
    verified: bool
    method: str  # "m2-mic" (an M2 MIC was checked), "no-anonce" (no M1/M3 of that attempt was captured)
    m2_count: int
    pmkid_match: bool | None  # PMKID in an M1 of this pair matched the PSK (None: no PMKID seen)

    def to_json(self) -> dict:
        return {"bssid": self.bssid, "sta": self.sta, "verified": self.verified, "method": self.method,
                "m2_count": self.m2_count, "pmkid_match": self.pmkid_match}


def key_observations(frames: Iterable[tuple[float, Frame]]) -> list[KeyObs]:
    """EAPOL-Key frames among (t_s, Frame) pairs; non-key and malformed EAPOL PDUs are skipped."""
    out = []
    for t_s, f in frames:
        if f.eapol is None:
            continue
        try:
            out.append(KeyObs(t_s, f.ta, f.ra, parse_key(f.eapol)))
        except MalformedFrame:
            continue
    return out


def capture_frames(path) -> list[tuple[float, Frame]]:
    frames = []
    for rec in read_frames(path):
        try:
            frames.append((rec.t_s, decode(rec.data, rec.linktype)))
        except MalformedFrame:
            continue
    return frames


def m2_checks(pmk: bytes, aa: bytes, spa: bytes, anonce: bytes, m2: EapolKey) -> bool:
    """True when the M2's MIC is the one the PSK (via ``pmk``) gives for this ANonce."""
    v = m2.descriptor_version
    if v not in (1, 2, 3):
        return False
    kck = wpa.kck(wpa.ptk(pmk, aa, spa, anonce, m2.nonce, version=v))
    return wpa.mic(kck, m2.mic_zeroed(), v) == m2.mic


def _anonces(obs: list[KeyObs], m2: KeyObs) -> tuple[bytes | None, list[bytes]]:
    """(AA, candidate ANonces, best first) for one M2."""
    rc = m2.key.replay_counter
    exact, other = [], []
    aa = m2.dst
    for o in obs:
        msg = o.key.message
        if msg not in (1, 3):
            continue
        if m2.dst is not None and o.src != m2.dst:
            continue
        if o.dst is not None and m2.src is not None and o.dst != m2.src:
            continue
        if (msg == 1 and o.key.replay_counter == rc) or (msg == 3 and o.key.replay_counter == rc + 1):
            exact.append(o)
        else:
            other.append(o)
    cands = exact + other
    if aa is None and cands:
        aa = cands[0].src
    seen, nonces = set(), []
    for o in cands:
        if o.key.nonce not in seen and any(o.key.nonce):
            seen.add(o.key.nonce)
            nonces.append(o.key.nonce)
    return aa, nonces


def verify(obs: list[KeyObs], ssid: bytes | str, passphrase: str) -> list[StationResult]:
    """One result per (AP, station) pair that sent an M2, in order of first M2."""
    pmk = wpa.pmk(passphrase, ssid)
    res: OrderedDict[tuple, list] = OrderedDict()  # (aa, spa) -> [verified, method, count]
    for m2 in obs:
        if m2.key.message != 2:
            continue
        aa, nonces = _anonces(obs, m2)
        spa = m2.src
        r = res.setdefault((aa, spa), [False, "no-anonce", 0])
        r[2] += 1
        if aa is None or spa is None or not nonces:
            continue
        r[1] = "m2-mic"
        if not r[0] and any(m2_checks(pmk, aa, spa, an, m2.key) for an in nonces):
            r[0] = True
    out = []
    for (aa, spa), (ok, method, count) in res.items():
        pm = None
        for o in obs:
            if o.key.message == 1 and o.src == aa and o.dst in (spa, None):
                p = o.key.pmkid()
                if p is not None and aa is not None and spa is not None:
                    pm = bool(pm) or p == wpa.pmkid(pmk, aa, spa)
        out.append(StationResult(mac_str(aa), mac_str(spa), ok, method, count, pm))
    return out


def pmkid_matches(obs: list[KeyObs], ssid: bytes | str, passphrase: str) -> list[tuple[str, str, bool]]:
    """(bssid, sta, matches) for every M1 carrying a PMKID (noted, never taken as proof of the station)."""
    pmk = wpa.pmk(passphrase, ssid)
    out = []
    for o in obs:
        p = o.key.pmkid() if o.key.message == 1 else None
        if p is not None and o.src is not None and o.dst is not None:
            out.append((mac_str(o.src), mac_str(o.dst), p == wpa.pmkid(pmk, o.src, o.dst)))
    return out


def verify_capture(path, ssid: bytes | str, passphrase: str) -> list[StationResult]:
    return verify(key_observations(capture_frames(path)), ssid, passphrase)


class Proof(NamedTuple):
    sta: bytes
    bssid: bytes
    ssid: bytes
    t_s: float


class HandshakeTracker:
    """Streaming verifier for the mission: push every frame, get a :class:`Proof` when an M2 checks.

    ``networks``: SSID -> PMK (compute with :func:`wpa.pmk` once; the passphrase itself is not kept).
    Remembers the last ``max_pairs`` (AA, SPA) pairs' ANonces (bounded under floods).
    """

    def __init__(self, networks: dict[bytes, bytes], max_pairs: int = 1024):
        self.networks = dict(networks)
        self.max_pairs = max_pairs
        self._anonce: OrderedDict[tuple[bytes, bytes], list[tuple[int, bytes]]] = OrderedDict()
        self.counters = {"m1": 0, "m2": 0, "verified": 0, "mismatch": 0, "no_anonce": 0}

    def push(self, t_s: float, frame: Frame) -> list[Proof]:
        if frame.eapol is None or frame.ta is None or frame.ra is None:
            return []
        try:
            key = parse_key(frame.eapol)
        except MalformedFrame:
            return []
        msg = key.message
        if msg in (1, 3):
            self.counters["m1"] += msg == 1
            lst = self._anonce.setdefault((frame.ta, frame.ra), [])
            self._anonce.move_to_end((frame.ta, frame.ra))
            rc = key.replay_counter - (msg == 3)
            if (rc, key.nonce) not in lst:
                lst.append((rc, key.nonce))
                del lst[:-8]
            while len(self._anonce) > self.max_pairs:
                self._anonce.popitem(last=False)
            return []
        if msg != 2:
            return []
        self.counters["m2"] += 1
        aa, spa = frame.ra, frame.ta
        cands = self._anonce.get((aa, spa), [])
        if not cands:
            self.counters["no_anonce"] += 1
            return []
        nonces = [n for rc, n in cands if rc == key.replay_counter] + [n for rc, n in cands
                                                                      if rc != key.replay_counter]
        for ssid, pmk in self.networks.items():
            if any(m2_checks(pmk, aa, spa, an, key) for an in nonces):
                self.counters["verified"] += 1
                return [Proof(spa, aa, ssid, t_s)]
        self.counters["mismatch"] += 1
        return []
