"""Target registry: which station MACs proved which network (and how), when heard, how many packets.

Only proven targets feed the estimator: pass ``registry.proven`` as the aggregator's ``accept``.
Several networks (several victims) per mission.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from wi2sar.runtime.frame import mac_str


@dataclass
class Target:
    mac: bytes
    ssid: bytes
    method: str  # "hostapd" (EAPOL-4WAY-HS-COMPLETED / AP-STA-CONNECTED) or "m2-mic" (offline verifier)
    proven_s: float
    bssid: bytes | None = None
    first_s: float | None = None
    last_s: float | None = None
    packets: int = 0

    def to_json(self) -> dict:
        return {"mac": mac_str(self.mac), "ssid": self.ssid.decode("utf-8", "replace"), "method": self.method,
                "bssid": mac_str(self.bssid), "proven_s": self.proven_s, "first_s": self.first_s,
                "last_s": self.last_s, "packets": self.packets}


@dataclass
class TargetRegistry:
    networks: tuple[bytes, ...] = ()
    targets: dict[bytes, Target] = field(default_factory=dict)
    proven: set[bytes] = field(default_factory=set)
    mismatches: dict[bytes, int] = field(default_factory=dict)  # AP-STA-POSSIBLE-PSK-MISMATCH per MAC

    def prove(self, mac: bytes, ssid: bytes, method: str, t_s: float, bssid: bytes | None = None) -> Target:
        """Record that ``mac`` proved knowledge of ``ssid``'s PSK (idempotent: first proof kept)."""
        t = self.targets.get(mac)
        if t is None:
            t = self.targets[mac] = Target(mac, ssid, method, t_s, bssid)
            self.proven.add(mac)
        return t

    def heard(self, mac: bytes, t_s: float, n: int = 1) -> None:
        t = self.targets.get(mac)
        if t is None:
            return
        if t.first_s is None:
            t.first_s = t_s
        t.last_s = t_s
        t.packets += n

    def mismatch(self, mac: bytes) -> None:
        self.mismatches[mac] = self.mismatches.get(mac, 0) + 1

    def is_target(self, mac: bytes | None) -> bool:
        return mac in self.proven

    def on_event(self, ev, ssid: bytes, t_s: float, bssid: bytes | None = None) -> Target | None:
        """Feed a :class:`wi2sar.runtime.hostapd.Event` from the AP serving ``ssid``."""
        if ev.mac is None:
            return None
        mac = bytes.fromhex(ev.mac.replace(":", ""))
        if ev.name in ("EAPOL-4WAY-HS-COMPLETED", "AP-STA-CONNECTED"):
            return self.prove(mac, ssid, "hostapd", t_s, bssid)
        if ev.name == "AP-STA-POSSIBLE-PSK-MISMATCH":
            self.mismatch(mac)
        return None

    def to_json(self) -> list[dict]:
        return [t.to_json() for t in self.targets.values()]
