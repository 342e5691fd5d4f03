"""``wi2sar mission --radio live --config onboard.toml``: the onboard service on the drone's companion computer.

This checkout's part: read and check the onboard config, find the radios, and show (``--dry-run``) every
system command the service runs -- monitor interfaces, one hostapd per NIC, capture on the monitor
sockets, the MAVLink link -- through the runtime's own ``hostapd`` module. Without Wi-Fi radios (any CI or
desktop machine) it says so and exits with status 3 before touching anything.
"""

from __future__ import annotations

import shlex
import tomllib
from pathlib import Path

from wi2sar.errors import UserError

NO_RADIOS_EXIT = 3


def load_onboard(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"--config {path}: onboard config not found (example: runtime/onboard.toml)")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    nics = data.get("nic_map", {}).get("nics", {})
    if not isinstance(nics, dict) or not nics:
        raise UserError(f"{path}: [nic_map.nics.<id>] tables with ap_interface/monitor_interface are required")
    for nid, n in nics.items():
        if not isinstance(n, dict) or not isinstance(n.get("ap_interface"), str):
            raise UserError(f"{path}: [nic_map.nics.{nid}] ap_interface: expected an interface name")
    nets = data.get("networks", [])
    if not isinstance(nets, list) or not nets or not all(isinstance(x, dict) and "ssid" in x for x in nets):
        raise UserError(f"{path}: [[networks]] with ssid and passphrase_file: at least one is required")
    ch = data.get("radio", {}).get("channel")
    if not isinstance(ch, int):
        raise UserError(f"{path}: [radio] channel: expected a Wi-Fi channel number")
    return data


def radios_present(interfaces: list[str], sys_net: Path = Path("/sys/class/net")) -> dict[str, bool]:
    """interface -> is it a wireless interface here (``/sys/class/net/<if>/wireless`` or ``phy80211``)."""
    return {i: (sys_net / i / "wireless").exists() or (sys_net / i / "phy80211").exists() for i in interfaces}


def plan_commands(cfg: dict, vehicle: str) -> list[str]:
    """The system commands of the live service, in order (no secrets: config files are named, not shown)."""
    from wi2sar.runtime.hostapd import ApSpec, Supervisor, interface_script

    radio = cfg["radio"]
    hdir = Path(radio.get("hostapd_dir", "/etc/wi2sar/hostapd"))
    ifaces = [n["ap_interface"] for n in cfg["nic_map"]["nics"].values()]
    cmds = []
    for net in cfg["networks"]:
        spec = ApSpec(net["ssid"].encode(), int(radio["channel"]), bool(radio.get("sae", False)),
                      radio.get("country"))
        cmds.append(f"# network {net['ssid']!r}: hostapd configs (0600) from passphrase file "
                    f"{net.get('passphrase_file', '?')} into {hdir}")
        cmds += [f"  {line.strip()}" for line in interface_script(ifaces, spec).splitlines()
                 if line.strip().startswith("iw dev") and " add " in line]
        sup = Supervisor([hdir / f"hostapd-{i}.conf" for i in ifaces], hdir / "monitor-interfaces.sh", dry_run=True)
        cmds += [f"  {c}" for c in sup.plan()]
    mons = [n.get("monitor_interface") or f"mon{n['ap_interface']}" for n in cfg["nic_map"]["nics"].values()]
    cmds.append(f"capture: AF_PACKET raw sockets on {', '.join(mons)} (radiotap, one event loop)")
    cmds.append(f"hostapd control: ATTACH on {radio.get('ctrl_dir', '/var/run/hostapd')}/<if> for each AP")
    cmds.append(f"autopilot: MAVLink {shlex.quote(vehicle)} (GUIDED, streams, setpoints)")
    rec = cfg.get("records", {})
    cmds.append(f"records: pcapng ring + snapshot log under {rec.get('dir', '/var/lib/wi2sar/missions')}")
    return cmds


def run_live(config: str, vehicle: str, dry_run: bool, echo) -> int:
    cfg = load_onboard(config)
    ifaces = [n["ap_interface"] for n in cfg["nic_map"]["nics"].values()]
    if dry_run:
        echo(f"wi2sar mission --radio live (dry run, config {config}): would run")
        for c in plan_commands(cfg, vehicle):
            echo(f"  {c}")
    present = radios_present(ifaces)
    missing = [i for i, ok in present.items() if not ok]
    if missing:
        echo(f"wi2sar: no Wi-Fi radios on this machine: {', '.join(missing)} not found in /sys/class/net "
             f"(the live service runs on the drone's companion computer with the NICs of {config}); "
             "nothing was started")
        return NO_RADIOS_EXIT
    if dry_run:
        return 0
    raise UserError("--radio live: the radios are present, but the live capture service of this checkout is not "
                    "built yet (wi2sar.runtime.capture.LiveCapture + mission loop wiring); use --dry-run")


__all__ = ["load_onboard", "radios_present", "plan_commands", "run_live", "NO_RADIOS_EXIT"]
