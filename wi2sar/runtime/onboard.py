"""The onboard configuration file (``runtime/onboard.toml``): radio, victim networks, NIC map, lens, records, limits."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from wi2sar.errors import UserError
from wi2sar.runtime.hostapd import hw_mode
from wi2sar.runtime.nicmap import NicMap, from_dict
from wi2sar.tomlfile import read_toml


class Network(NamedTuple):
    ssid: str
    passphrase_file: Path


class Onboard(NamedTuple):
    channel: int
    sae: bool
    country: str | None
    hostapd_dir: Path
    ctrl_dir: str
    timeout_s: float
    networks: tuple[Network, ...]
    nic_map: NicMap
    layout: Path
    design_bundle: Path | None
    records_dir: Path
    ring_max_bytes: int
    ring_max_files: int
    limits: dict


def load_onboard(path: str | Path) -> Onboard:
    """Parse and check an onboard TOML file (passphrases are not read here: only their file paths)."""
    path = Path(path)
    d = read_toml(path, "onboard config")
    radio = d.get("radio", {})
    ch = radio.get("channel")
    if not isinstance(ch, int):
        raise UserError(f"{path}: [radio] channel: expected an integer channel number")
    try:
        hw_mode(ch)
    except UserError:
        raise UserError(f"{path}: [radio] channel: {ch} is not a 2.4 GHz (1-14) or 5 GHz (32-177) channel") from None
    nets = d.get("networks")
    if not isinstance(nets, list) or not nets:
        raise UserError(f"{path}: [[networks]] expected: one per victim network, with ssid and passphrase_file")
    networks = []
    for k, n in enumerate(nets, 1):
        if not isinstance(n, dict) or not n.get("ssid") or not n.get("passphrase_file"):
            raise UserError(f"{path}: [[networks]] #{k}: needs ssid and passphrase_file")
        networks.append(Network(str(n["ssid"]), Path(n["passphrase_file"])))
    nm = d.get("nic_map")
    if not isinstance(nm, dict):
        raise UserError(f"{path}: [nic_map.nics.<id>] tables expected (one per NIC)")
    lens = d.get("lens", {})
    if not lens.get("layout"):
        raise UserError(f"{path}: [lens] layout: expected the antenna layout file path")
    rec = d.get("records", {})
    return Onboard(ch, bool(radio.get("sae", False)), radio.get("country"),
                   Path(radio.get("hostapd_dir", "/etc/wi2sar/hostapd")),
                   str(radio.get("ctrl_dir", "/var/run/hostapd")),
                   float(radio.get("timeout_ms", 50)) / 1e3, tuple(networks), from_dict(nm, f"{path}: [nic_map]"),
                   Path(lens["layout"]), Path(lens["design_bundle"]) if lens.get("design_bundle") else None,
                   Path(rec.get("dir", "/var/lib/wi2sar/missions")), int(rec.get("ring_max_mb", 64)) << 20,
                   int(rec.get("ring_max_files", 16)), dict(d.get("limits", {})))
