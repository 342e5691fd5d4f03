"""The mission's frame pipeline: captured bytes -> parse -> handshake -> target registry -> snapshots.

One job: turn what the NICs delivered in a tick (``Capture(nic, t_s, bytes)`` from any radio source) into what the
mission needs to know -- which stations proved the passphrase (WPA2 M2 MIC, or hostapd's own view on a live
flight), when each transmitter was first and last heard, and the per-packet RSS snapshots of proven targets
(:class:`wi2sar.runtime.aggregate.SnapshotAggregator`). It keeps the counters and the NICs' health; a malformed
frame is counted and skipped, never raised. What it learns comes back as :class:`FrameEvents`; writing files is
the recorder's job, deciding is guidance's.
"""

from __future__ import annotations

from collections import defaultdict
from typing import NamedTuple

import numpy as np

from wi2sar.runtime.aggregate import SnapshotAggregator
from wi2sar.runtime.frame import MalformedFrame, mac_bytes
from wi2sar.runtime.handshake import HandshakeTracker
from wi2sar.runtime.radiotap import parse_frame
from wi2sar.runtime.targets import TargetRegistry


class Proven(NamedTuple):
    """A station that proved the passphrase: MAC, network, how (m2-mic | hostapd), when, through which BSS."""

    sta: bytes
    ssid: bytes
    method: str
    t_s: float
    bssid: bytes | None


class FrameEvents(NamedTuple):
    """One tick's result: newly proven stations, snapshots of proven targets, frames to keep (nic, t_s, bytes: a
    proven target's or a handshake), targets heard (mac -> last time), and health events (kind, text)."""

    proven: list[Proven]
    snapshots: list
    kept: list[tuple[str, float, bytes]]
    heard: dict[bytes, float]
    health: list[tuple[str, str]]


class FramePipeline:
    """Parse -> handshake -> registry -> aggregate, for the networks ``pmks`` (ssid -> PMK) on the NICs of ``nmap``.

    ``timeout_s``: the aggregator's (a snapshot is emitted when every NIC reported or this long passed);
    ``nic_silent_s``: a NIC that delivers nothing (every monitor hears its own AP's beacons at 10 Hz) for this
    long is reported silent."""

    def __init__(self, pmks: dict[bytes, bytes], nmap, layout, timeout_s: float = 0.05, nic_silent_s: float = 2.0):
        self.registry = TargetRegistry(tuple(pmks))
        self.tracker = HandshakeTracker(pmks)
        self.agg = SnapshotAggregator(nmap, layout, timeout_s=timeout_s, accept=self.registry.proven)
        self.counters: dict[str, int] = defaultdict(int)
        self.first_heard: dict[bytes, float] = {}
        self.nic_last: dict[str, float] = dict.fromkeys(nmap.ids, 0.0)
        self.nic_silent: set[str] = set()
        self.nic_silent_s = nic_silent_s
        self._malformed_reported = 0
        self._antennas = nmap.antenna_positions(layout)  # nic -> {chain: antenna index}
        self._n = layout.n
        self._listening: tuple[frozenset, np.ndarray] | None = None

    def listening(self) -> np.ndarray:
        """(n_antennas,) bool: the antennas of the NICs that are delivering frames (not reported silent); the same
        array until that changes (read it, do not write it)."""
        key = frozenset(self.nic_silent)
        if self._listening is None or self._listening[0] != key:
            out = np.zeros(self._n, bool)
            for nic, chains in self._antennas.items():
                if nic not in self.nic_silent:
                    out[list(chains.values())] = True
            out.flags.writeable = False
            self._listening = (key, out)
        return self._listening[1]

    @property
    def proven(self) -> set[bytes]:
        return self.registry.proven

    def push(self, captures, t_end_s: float, hostapd_events=()) -> FrameEvents:
        """Everything delivered up to ``t_end_s`` (captures sorted by time); ``hostapd_events``: (ssid, event) of a
        live source's hostapd (a completed 4-way handshake proves the passphrase too)."""
        proven_now: list[Proven] = []
        for ssid, ev in hostapd_events:
            if ev.name in ("AP-STA-CONNECTED", "EAPOL-4WAY-HS-COMPLETED") and ev.mac:
                sta = mac_bytes(ev.mac)
                if sta not in self.registry.proven:
                    self.registry.prove(sta, ssid, "hostapd", t_end_s)
                    proven_now.append(Proven(sta, ssid, "hostapd", t_end_s, None))
        proven, push, snaps, kept, heard = self.registry.proven, self.agg.push, [], [], {}
        n_ok = 0
        for nic, t_c, data in captures:
            try:
                fr = parse_frame(data)
            except MalformedFrame:
                self.counters["malformed"] += 1
                continue
            n_ok += 1
            self.nic_last[nic] = t_c
            ta = fr.ta
            if ta is not None and ta not in self.first_heard:
                self.first_heard[ta] = t_c
            for proof in self.tracker.push(t_c, fr):
                if proof.sta not in proven:
                    self.registry.prove(proof.sta, proof.ssid, "m2-mic", t_c, proof.bssid)
                    proven_now.append(Proven(proof.sta, proof.ssid, "m2-mic", t_c, proof.bssid))
            if ta in proven or fr.eapol is not None:
                kept.append((nic, t_c, data))
                self.registry.heard(ta, t_c)
                heard[ta] = t_c
            got = push(nic, t_c, fr)
            if got:
                snaps += got
        self.counters["frames"] += n_ok
        snaps += self.agg.flush(t_end_s)
        return FrameEvents(proven_now, snaps, kept, heard, self._health(t_end_s))

    def _health(self, t_s: float) -> list[tuple[str, str]]:
        out = []
        for nic, last in self.nic_last.items():
            if t_s - last > self.nic_silent_s and nic not in self.nic_silent:
                self.nic_silent.add(nic)
                out.append(("fault", f"NIC {nic} silent since {last:.1f} s; snapshots continue from the other NICs"))
            elif nic in self.nic_silent and t_s - last < 1.0:
                self.nic_silent.discard(nic)
                out.append(("recovered", f"NIC {nic} reports frames again"))
        bad = self.counters["malformed"]
        if bad != self._malformed_reported:
            out.append(("fault", f"{bad - self._malformed_reported} malformed frames rejected (counted, loop "
                        "continues)"))
            self._malformed_reported = bad
        return out

    def stats(self) -> dict:
        """The pipeline's counters for the mission's result."""
        return {"frames": self.counters["frames"], "malformed": self.counters["malformed"],
                "aggregator": dict(self.agg.counters), "handshake": dict(self.tracker.counters)}


__all__ = ["FramePipeline", "FrameEvents", "Proven"]
