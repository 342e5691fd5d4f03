"""NIC map: each NIC's id (the layout tag prefix), AP/monitor interfaces, BSSID, and chain -> antenna wiring.

TOML (``runtime/nicmap.example.toml``)::

    [nics.TR4c]                      # layout antennas TR4c_1 (chain a) and TR4c_2 (chain b)
    ap_interface = "wlan0"
    monitor_interface = "monwlan0"
    mac = "00:11:22:33:44:4c"        # the AP's BSSID: its own transmissions echo to the monitor
    chains = [1, 2]                  # radiotap antenna index i -> layout chain chains[i] (default [1, 2])
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from wi2sar.errors import UserError
from wi2sar.runtime.frame import mac_bytes
from wi2sar.tomlfile import read_toml


class Nic(NamedTuple):
    id: str
    ap_interface: str | None
    monitor_interface: str | None
    mac: bytes | None
    chains: tuple[int, ...] = (1, 2)


class NicMap(NamedTuple):
    nics: tuple[Nic, ...]
    source: str = "<nic map>"

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(n.id for n in self.nics)

    def by_monitor(self) -> dict[str, str]:
        """monitor interface name -> NIC id."""
        return {n.monitor_interface: n.id for n in self.nics if n.monitor_interface}

    def own_macs(self) -> frozenset[bytes]:
        return frozenset(n.mac for n in self.nics if n.mac)

    def antenna_positions(self, layout) -> dict[str, dict[int, int]]:
        """NIC id -> {radiotap antenna index -> position in ``layout``}; every layout antenna must be wired."""
        if not layout.nics:
            raise UserError(f"layout {layout.name!r}: tags do not name NIC and chain (expected TR<nic>_<chain>)")
        pos = {(nic, ch): i for i, (nic, ch) in enumerate(zip(layout.nics, layout.chains, strict=True))}
        out: dict[str, dict[int, int]] = {}
        for n in self.nics:
            out[n.id] = {a: pos[(n.id, ch)] for a, ch in enumerate(n.chains) if (n.id, ch) in pos}
        unwired = sorted(f"{nic}_{ch}" for nic, ch in pos if nic not in out or pos[(nic, ch)] not in out[nic].values())
        if unwired:
            raise UserError(f"{self.source}: layout {layout.name!r} antennas {', '.join(unwired)} have no NIC in the "
                            f"map (NIC ids: {', '.join(self.ids) or 'none'})")
        return out


def from_dict(data: dict, source: str) -> NicMap:
    nics = data.get("nics")
    if not isinstance(nics, dict) or not nics:
        raise UserError(f"{source}: [nics.<id>] tables expected (one per NIC, id = layout tag prefix)")
    out = []
    for nid, d in nics.items():
        if not isinstance(d, dict):
            raise UserError(f"{source}: [nics.{nid}] must be a table")
        mac = d.get("mac")
        try:
            macb = mac_bytes(mac) if mac else None
        except ValueError:
            raise UserError(f"{source}: [nics.{nid}] mac: expected aa:bb:cc:dd:ee:ff, got {mac!r}") from None
        chains = d.get("chains", [1, 2])
        if not isinstance(chains, list) or not all(isinstance(c, int) and c >= 1 for c in chains):
            raise UserError(f"{source}: [nics.{nid}] chains: expected a list of layout chain numbers like [1, 2]")
        ap, mon = d.get("ap_interface"), d.get("monitor_interface")
        if mon is None and ap:
            mon = f"mon{ap}"[:15]
        out.append(Nic(str(nid), ap, mon, macb, tuple(chains)))
    return NicMap(tuple(out), source)


def load_nic_map(path: str | Path) -> NicMap:
    path = Path(path)
    data = read_toml(path, "NIC map file")
    if "nic_map" in data and "nics" not in data:  # onboard.toml may nest it
        data = data["nic_map"]
    return from_dict(data, str(path))


def from_layout(layout, macs: dict[str, bytes] | None = None) -> NicMap:
    """A NIC map with one NIC per distinct layout NIC id, chains 1, 2 (handy for simulation)."""
    ids = list(dict.fromkeys(layout.nics))
    return NicMap(tuple(Nic(i, None, None, (macs or {}).get(i)) for i in ids), f"layout {layout.name}")
