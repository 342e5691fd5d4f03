"""``wi2sar mission --radio live --config onboard.toml``: the onboard service on the drone's companion computer.

The same mission loop as the simulator (``wi2sar.mission.loop.run_mission``), with real sources: hostapd
configs and one hostapd per NIC (``runtime.hostapd.Supervisor``), monitor interfaces (the ``iw`` script),
``runtime.capture.LiveCapture`` on the monitor interfaces feeding the same parser / M2-MIC verifier /
aggregator, hostapd control events (``EventWatcher``: AP-STA-CONNECTED ...) into the target registry, the
estimator and the flight link; one log folder. ``--dry-run`` shows every system command; without Wi-Fi
radios (any CI or desktop machine) or without root it says so in one line and exits with status 3.
"""

from __future__ import annotations

import os
import shlex
import time
from pathlib import Path
from typing import NamedTuple

from wi2sar.errors import UserError
from wi2sar.tomlfile import read_toml

NO_RADIOS_EXIT = 3


def load_onboard(path: str | Path) -> dict:
    """The onboard config as a dict, after the runtime's own validation (one-line errors naming the key)."""
    from wi2sar.runtime.onboard import load_onboard as validate

    validate(path)
    return read_toml(path, "onboard config")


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


class Capture(NamedTuple):
    """One received frame for the mission loop (what ``RadioWorld.step`` returns for the simulated radios)."""

    nic: str
    t_s: float  # mission time
    data: bytes


class FrameSource:
    """The mission loop's radio side from real captures: ``CaptureEvent`` s (``LiveCapture`` on the monitor
    interfaces, or ``capture.replay`` of pcapng files) in the interface of the simulated ``RadioWorld``:
    ``nic_ids``, ``bssids``, ``step(t0_s, t1_s, pose) -> [Capture]``, ``stations`` (no truth: empty),
    ``counters``; plus ``hostapd_events() -> [(ssid, Event)]`` (EventWatcher) and ``poll()`` (Supervisor).

    Times: ``zero(mission_t_s)`` ties the first frame (replay) or the wall clock (live) to mission time.
    ``live=True`` reads the events in a thread (the socket loop blocks); replay pulls them per step.
    """

    stations: tuple = ()

    def __init__(self, events, nic_ids: list[str], bssids: dict[str, bytes], *, live: bool = False,
                 watcher=None, supervisor=None, iface_ssid: dict[str, bytes] | None = None, closers=()):
        import queue
        import threading

        self.nic_ids, self.bssids = list(nic_ids), dict(bssids)
        self.counters = {"capture_events": 0, "capture_unmapped": 0, "hostapd_restarts": 0}
        self.live, self.watcher, self.supervisor = live, watcher, supervisor
        self.iface_ssid = iface_ssid or {}
        self._closers = list(closers)
        self._events = iter(events)
        self._peek = None
        self._offset: float | None = None
        self._zero_t = 0.0
        self._q = queue.SimpleQueue() if live else None
        if live:
            def pump():
                for ev in self._events:
                    self._q.put(ev)

            threading.Thread(target=pump, name="wi2sar-capture", daemon=True).start()

    def zero(self, mission_t_s: float) -> None:
        self._zero_t = float(mission_t_s)
        if self.live:
            self._offset = time.time() - self._zero_t

    def _map(self, ev) -> float:
        if self._offset is None:  # replay: the first frame is at the zero time
            self._offset = ev.t_s - self._zero_t
        return ev.t_s - self._offset

    def step(self, t0_s: float, t1_s: float, pose=None) -> list[Capture]:
        out = []
        while True:
            if self.live:
                try:
                    ev = self._q.get_nowait()
                except Exception:  # noqa: BLE001 -- queue.Empty
                    break
            else:
                ev = self._peek if self._peek is not None else next(self._events, None)
                self._peek = None
                if ev is None:
                    break
                if self._map(ev) >= t1_s:
                    self._peek = ev
                    break
            self.counters["capture_events"] += 1
            if ev.nic_id is None:
                self.counters["capture_unmapped"] += 1
                continue
            out.append(Capture(ev.nic_id, self._map(ev), ev.data))
        return out

    def hostapd_events(self) -> list:
        if self.watcher is None:
            return []
        return [(self.iface_ssid.get(i, b""), ev) for i, ev in self.watcher.poll(0.0)]

    def poll(self) -> list:
        if self.supervisor is None:
            return []
        restarted = self.supervisor.poll()
        self.counters["hostapd_restarts"] += len(restarted)
        return restarted

    def close(self) -> None:
        for c in (self.watcher, self.supervisor, *self._closers):
            try:
                if c is not None:
                    (c.stop if hasattr(c, "stop") else c.close)()
            except Exception:  # noqa: BLE001 -- teardown is best effort
                pass


def live_setup(cfg: dict, config: str | Path) -> tuple[FrameSource, list]:
    """Write the hostapd configs (0600), bring up the monitor interfaces, start one hostapd per NIC
    (``Supervisor``), open ``LiveCapture`` on the monitor interfaces and an ``EventWatcher`` on the APs.

    Returns (FrameSource, networks as (ssid, passphrase)); needs root (raises UserError otherwise)."""
    from wi2sar.runtime.capture import LiveCapture
    from wi2sar.runtime.frame import mac_bytes
    from wi2sar.runtime.hostapd import ApSpec, EventWatcher, Supervisor, write_configs
    from wi2sar.runtime.secrets import read_passphrase

    radio = cfg["radio"]
    nics = cfg["nic_map"]["nics"]
    ifaces = [n["ap_interface"] for n in nics.values()]
    net = cfg["networks"][0]  # one SSID per AP (one hostapd per NIC); several networks need multi-BSS
    secret = read_passphrase(net["passphrase_file"])
    spec = ApSpec(net["ssid"].encode(), int(radio["channel"]), bool(radio.get("sae", False)), radio.get("country"))
    hdir = Path(radio.get("hostapd_dir", "/etc/wi2sar/hostapd"))
    paths = write_configs(spec, ifaces, secret, hdir)
    sup = Supervisor([p for p in paths if p.suffix == ".conf"], hdir / "monitor-interfaces.sh")
    sup.start()
    mons = {n.get("monitor_interface") or f"mon{n['ap_interface']}": nid for nid, n in nics.items()}
    cap = LiveCapture(mons)
    watcher = EventWatcher(radio.get("ctrl_dir", "/var/run/hostapd"), ifaces)
    bssids = {}
    for nid, n in nics.items():
        mac = n.get("mac") or (Path("/sys/class/net") / n["ap_interface"] / "address").read_text().strip()
        bssids[nid] = mac_bytes(mac)
    src = FrameSource(cap.events(), list(nics), bssids, live=True, watcher=watcher, supervisor=sup,
                      iface_ssid={i: spec.ssid for i in ifaces}, closers=[cap])
    return src, [(net["ssid"], secret.reveal())]


def live_scenario(sc, cfg: dict, networks: list[tuple[str, str]]):
    """The search plan (area, search, drone altitude/speed) from the scenario; networks and lens from the
    onboard config."""
    import dataclasses

    from wi2sar.sim.scenario import Network

    lens = cfg.get("lens", {})
    drone = sc.drone
    if lens.get("layout"):
        drone = dataclasses.replace(drone, layout=str(lens["layout"]))
    nets = tuple(Network(name=f"net{k}", ssid=s, passphrase=p) for k, (s, p) in enumerate(networks))
    return dataclasses.replace(sc, networks=nets, victims=(), bystanders=(), faults=(), drone=drone)


def run_live(config: str, vehicle: str, dry_run: bool, echo, scenario: str | None = None,
             out: str | None = None, progress: bool = True) -> int:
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
    if os.geteuid() != 0:
        echo("wi2sar: the live service needs root (hostapd, iw, AF_PACKET raw sockets); nothing was started")
        return NO_RADIOS_EXIT
    if not scenario or not out:
        raise UserError("--radio live needs --scenario PLAN.toml (search area and plan) and --out DIR")
    if vehicle == "sim":
        raise UserError("--radio live needs --vehicle CONN (the autopilot's MAVLink connection)")
    from wi2sar.mission.loop import run_mission
    from wi2sar.sim.scenario import load_scenario

    src, nets = live_setup(cfg, config)
    try:
        sc = live_scenario(load_scenario(scenario), cfg, nets)
        res = run_mission(sc, out, vehicle=vehicle, progress=progress, radio=src)
    finally:
        src.close()
    echo(f"live mission: {len(res['targets'])} target(s); logs in {res['out']}")
    return 0


__all__ = ["load_onboard", "radios_present", "plan_commands", "run_live", "NO_RADIOS_EXIT", "FrameSource",
           "Capture", "live_setup", "live_scenario"]
