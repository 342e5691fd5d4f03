"""The live radio path whole: radio sources (PcapSource, LiveSource), the onboard service's plan and radio check,
and a simulated mission's per-NIC recording replayed through the live capture path to the same decisions."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from wi2sar.errors import UserError
from wi2sar.mission.sources import FrameSource, LiveSource, PcapSource
from wi2sar.runtime.capture import CaptureEvent
from wi2sar.runtime.pcap import PcapngWriter, pcap_header, pcap_record
from wi2sar.runtime.radiotap import encode_header

PSK = "test-only-passphrase-77"
SCENARIO = f"""
[scenario]
name = "test-replay"
duration_s = 400.0

[area]
center_lat_deg = 22.4029
center_lon_deg = 114.2768
width_m = 120.0
height_m = 120.0

[[vegetation]]
name = "trees"
kind = "forest"
rect_m = [0.0, 0.0, 60.0, 60.0]
canopy_height_m = 6.0

[radio]
# a well-calibrated array (no lens error field): these tests check the radio path, not the estimator's accuracy
rician_k_db = 10.0
foliage_k_db = 10.0
antenna_gain_error_db = 1.0
beam_error_db = 0.0

[drone]
layout = "{{layout}}"
alt_m = 40.0
speed_ms = 3.0

[search]
spacing_m = 60.0
stop_elevation_deg = 78.0
stop_count = 3
guided_speed_ms = 3.0
final_alt_m = 25.0
max_targets = 1

[[network]]
name = "fam"
ssid = "TestFamilyNet"
passphrase = "{PSK}"

[[victim]]
name = "phone"
network = "fam"
east_m = 25.0
north_m = 20.0
power_mode = "active"

[[bystander]]
name = "other"
ssid = "NotOurs"
east_m = -20.0
north_m = 10.0
count = 2

[[fault]]
kind = "malformed-burst"
start_s = 5.0
count = 60

[[fault]]
kind = "nic-silent"
nic = "TR60"
start_s = 8.0
duration_s = 12.0

[[fault]]
kind = "mavlink-loss"
start_s = 25.0
duration_s = 10.0
"""


def _frame(ta: bytes, seq: int, chains=((0, -50), (1, -55))) -> bytes:
    return encode_header(2437, -50, chains) + bytes([0x08, 0x01, 0, 0]) + bytes(6) + ta + bytes(6) \
        + (seq << 4).to_bytes(2, "little")


# ---------------------------------------------------------------- PcapSource


def _write(path, name, frames, description="", mac=None):
    with PcapngWriter(path, name, description=description, mac=mac) as w:
        for t, data in frames:
            w.write(t, data)


def test_pcap_source_names_nics_merges_and_paces(tmp_path):
    ta = bytes.fromhex("3e7a94564591")
    _write(tmp_path / "a.pcapng", "monwlan0", [(1.0, _frame(ta, 1)), (1.3, _frame(ta, 3))], mac=b"\x02" * 6)
    _write(tmp_path / "TR6c.pcapng", "whatever0", [(1.1, _frame(ta, 2)), (2.5, _frame(ta, 4))])
    _write(tmp_path / "c.pcapng", "x", [(1.2, _frame(ta, 5))], description="wi2sar NIC TR8c")
    (tmp_path / "d.pcap").write_bytes(pcap_header(105) + pcap_record(1.25, bytes(30)))  # bare 802.11: skipped
    src = PcapSource(tmp_path, nic_map={"monwlan0": "TR4c"}, nics=["TR4c", "TR6c", "TR8c", "d"])
    assert src.nic_ids == ["TR4c", "TR6c", "TR8c", "d"] and src.bssids == {"TR4c": b"\x02" * 6}
    assert src.interfaces["TR4c"] == "monwlan0" and src.stations == []
    src.zero(0.0)
    first = src.step(0.0, 1.2, None)  # mission seconds: replayed at the recorded times (epoch 0)
    assert [(c.nic, c.t_s) for c in first] == [("TR4c", 1.0), ("TR6c", 1.1)]
    assert src.step(1.2, 1.4, None) == [("TR8c", 1.2, _frame(ta, 5)), ("TR4c", 1.3, _frame(ta, 3))]
    assert src.step(1.4, 2.0, None) == [] and [c.t_s for c in src.step(2.0, 99.0, None)] == [2.5]
    assert src.counters["capture_not_radiotap"] == 1 and src.counters["capture_events"] == 5
    with pytest.raises(UserError, match="not a NIC of the layout"):
        PcapSource(tmp_path / "a.pcapng", nics=["TR4c"])


def test_pcap_source_maps_a_real_flights_unix_times_to_mission_time(tmp_path):
    ta = bytes.fromhex("3e7a94564591")
    t0 = 1_745_000_000.123456
    _write(tmp_path / "x.pcapng", "monwlan0", [(t0, _frame(ta, 1)), (t0 + 0.5, _frame(ta, 2))])
    src = PcapSource(tmp_path, nic_map={"monwlan0": "TR4c"})
    src.zero(10.0)
    caps = src.step(10.0, 10.4, None)
    assert [c.nic for c in caps] == ["TR4c"] and caps[0].t_s == 10.0
    (c,) = src.step(10.4, 11.0, None)
    assert abs(c.t_s - 10.5) < 1e-6
    src = PcapSource(tmp_path, nic_map={"monwlan0": "TR4c"}, epoch_s=t0 - 3.0)  # the Unix time of mission zero
    src.zero(0.0)
    assert src.step(0.0, 2.9, None) == []
    assert [round(c.t_s, 6) for c in src.step(2.9, 3.2, None)] == [3.0]
    assert [round(c.t_s, 6) for c in src.step(3.2, 3.6, None)] == [3.5]


# ---------------------------------------------------------------- LiveSource


class FakeCapture:
    """LiveCapture's interface: drain() returns what the sockets hold, lost/reopen() for a vanished monitor."""

    def __init__(self):
        self.queue, self.lost, self.closed = [], [], False

    def drain(self):
        out, self.queue = sorted(self.queue, key=lambda e: e.t_s), []
        return out

    def reopen(self):
        back, self.lost = self.lost, []
        return back

    def close(self):
        self.closed = True


def _ev(nic, t, data=b"x"):
    return CaptureEvent(nic, t, None, None, 0, "mon", data)


def test_live_source_maps_kernel_times_and_drops_the_backlog():
    cap = FakeCapture()
    now = [1000.0]
    src = LiveSource(cap, ["A", "B"], {"A": b"\x02" * 6}, interfaces={"A": "monwlan0", "B": "monwlan1"},
                     clock=lambda: now[0])
    cap.queue = [_ev("A", 999.0)]  # heard during takeoff
    src.zero(5.0)  # wall 1000 s = mission 5 s
    assert src.counters["capture_before_zero"] == 1
    cap.queue = [_ev("B", 1000.30), _ev("A", 1000.10), _ev(None, 1000.2), _ev("A", 999.99)]
    now[0] = 1000.4
    caps = src.step(5.2, 5.6, None)
    assert [(c.nic, round(c.t_s, 6)) for c in caps] == [("A", 5.1), ("B", 5.3)]
    assert src.counters["capture_unmapped"] == 1 and src.counters["capture_before_zero"] == 2
    cap.lost = ["monwlan1"]
    assert src.poll() == [] and src.counters["monitor_back"] == 1 and cap.lost == []
    src.close()
    assert cap.closed and src.live


# ---------------------------------------------------------------- the onboard service


def _iw(list_text, dev_text):
    return lambda *a: {"list": list_text, "dev": dev_text}[a[0]]


def test_radio_check_refuses_before_hostapd(root, tmp_path):
    """Two networks on AX200s (one AP interface each): one line naming every NIC, and nothing written or started."""
    from wi2sar.mission.live import live_setup
    from wi2sar.runtime.onboard import load_onboard

    text = (root / "runtime" / "onboard.toml").read_text().replace('"/etc/wi2sar/hostapd"', f'"{tmp_path / "h"}"')
    cfg = tmp_path / "onboard.toml"
    cfg.write_text(text)
    ob = load_onboard(cfg)
    ax200 = (root / "tests" / "data" / "iw-list-ax200.txt").read_text()
    dev = "".join(f"phy#{k % 2}\n\tInterface wlan{k}\n" for k in range(5))
    with pytest.raises(UserError) as exc:
        live_setup(ob, iw=_iw(ax200, dev))
    msg = str(exc.value)
    assert "\n" not in msg and "nothing was started" in msg and "wlan4: phy0: allows 1 AP interface" in msg
    assert not (tmp_path / "h").exists()  # no hostapd config written, no hostapd run


def test_dry_run_shows_every_network_on_every_nic(root):
    p = subprocess.run([sys.executable, "-m", "wi2sar", "mission", "--radio", "live", "--config",
                        str(root / "runtime" / "onboard.toml"), "--dry-run"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 3, p.stderr
    err = p.stderr
    assert "radio check" in err and "2 BSSes on channel 6" in err
    for k in range(5):
        assert f"hostapd-wlan{k}.conf: wlan{k} 'Family Home WiFi' NIC MAC, wlan{k}_1 'Chen-5G'" in err
    assert "wlan4_1" in err.split("hostapd control:")[1] and "aggregation timeout 50 ms" in err
    assert "64 MiB x 16 files" in err and "kernel receive timestamps" in err


# ---------------------------------------------------------------- replay of a simulated mission


def _scenario(root, tmp_path):
    from wi2sar.sim.scenario import load_scenario

    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace("{layout}", str(root / "lenses" / "layouts" / "paper-2024.json")))
    return load_scenario(path)


def _distance_m(a, b):
    return math.hypot((a["lat"] - b["lat"]) * 111_320.0,
                      (a["lon"] - b["lon"]) * 111_320.0 * math.cos(math.radians(a["lat"])))


def test_recorded_frames_replay_to_the_same_decisions(root, tmp_path):
    """A simulated mission writes OUT/nic/<nic>.pcapng; replayed through PcapSource (the live capture path: events,
    the loop's own parser) on the built-in vehicle it proves and locates the same target at the same times and
    place, every decision the same, and its own recording of what it was fed is byte-identical."""
    from wi2sar.mission.loop import run_mission
    from wi2sar.mission.sources import pcap_source_for
    from wi2sar.runtime.pcap import read_frames

    sc = _scenario(root, tmp_path)
    a = run_mission(sc, tmp_path / "a", seed=4, progress=False, write_pictures=False)
    nic_dir = tmp_path / "a" / "nic"
    files = sorted(nic_dir.glob("*.pcapng"))
    start = json.loads((tmp_path / "a" / "mission.jsonl").read_text().splitlines()[0])
    assert [f.stem for f in files] == sorted(start["nics"]) and (nic_dir / "truth.jsonl").is_file()
    assert sum(1 for f in files for _ in read_frames(f)) == a["counters"]["frames"] + a["counters"]["malformed"]
    src = pcap_source_for(sc, nic_dir)
    b = run_mission(sc, tmp_path / "b", seed=4, progress=False, write_pictures=False, radio=src)
    assert set(b) == set(a)
    (ta,), (tb,) = a["targets"], b["targets"]
    assert ta["proven"] and ta["located_s"] is not None
    assert (tb["id"], tb["mac"], tb["proven"]) == (ta["id"], ta["mac"], ta["proven"])
    assert abs(tb["proven_s"] - ta["proven_s"]) <= 2.0 and abs(tb["located_s"] - ta["located_s"]) <= 2.0
    assert _distance_m(ta, tb) <= 1.0
    assert b["counters"]["aggregator"] == a["counters"]["aggregator"]
    assert b["counters"]["handshake"] == a["counters"]["handshake"]
    da = [json.loads(x) for x in (tmp_path / "a" / "decisions.jsonl").read_text().splitlines()]
    db = [json.loads(x) for x in (tmp_path / "b" / "decisions.jsonl").read_text().splitlines()]
    assert len(da) == len(db) > 5
    for x, y in zip(da, db, strict=True):  # the same decisions: the simulated NICs stamp frames in nanoseconds,
        _same(x, y)                          # as the pcapng holds them, so the replay is fed the same numbers
    for f in files:
        assert (tmp_path / "b" / "nic" / f.name).read_bytes() == f.read_bytes()


def _same(x, y, tol: float = 1e-6) -> None:
    if isinstance(x, dict):
        assert isinstance(y, dict) and set(x) == set(y), (x, y)
        for k in x:
            _same(x[k], y[k], tol)
    elif isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y), (x, y)
        for a, b in zip(x, y, strict=True):
            _same(a, b, tol)
    elif isinstance(x, float) or isinstance(y, float):
        assert abs(x - y) <= tol * max(1.0, abs(x)), (x, y)
    else:
        assert x == y


def test_radio_world_honours_the_source_interface(root, tmp_path):
    """RadioWorld.step returns only the captures with t0 <= t < t1: a frame a station sends in the step that lands
    after t1 (a handshake's later messages, a probe's second request) comes with the next step, as a NIC delivers
    it -- so a replay of the recording processes every frame in the same step as the original mission."""
    from wi2sar.array import load_layout
    from wi2sar.sim.world import Pose, RadioWorld

    sc = _scenario(root, tmp_path)
    world = RadioWorld(sc, load_layout(sc.resolve(sc.drone.layout)), 4)
    outside = 0
    for k in range(300):
        t0 = 0.2 * k
        caps = world.step(t0, t0 + 0.2, Pose(np.array([20.0, 20.0, -30.0]), np.eye(3)))
        outside += sum(1 for c in caps if not t0 <= c.t_s < t0 + 0.2)
    assert outside == 0


def test_cli_replays_a_recording_with_the_same_json_keys(root, tmp_path):
    """`wi2sar mission ... --radio pcap --from DIR/nic` on a simulated mission's recording: the same JSON keys, the
    same target proven at the same time; a missing --from is a one-line error."""
    from wi2sar.mission.loop import run_mission

    sc_path = tmp_path / "s.toml"
    sc_path.write_text(SCENARIO.replace("{layout}", str(root / "lenses" / "layouts" / "paper-2024.json")))
    a = run_mission(_scenario(root, tmp_path), tmp_path / "a", seed=4, progress=False, write_pictures=False)
    assert len(list((tmp_path / "a" / "nic").glob("*.pcapng"))) == 5
    p = subprocess.run([sys.executable, "-m", "wi2sar", "mission", "--scenario", str(sc_path), "--seed", "4",
                        "--out", str(tmp_path / "b"), "--json", "--quiet", "--no-pictures", "--radio", "pcap",
                        "--from", str(tmp_path / "a" / "nic")], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    b = json.loads(p.stdout)
    assert set(a) == set(b) and a["victims"] == b["victims"] == 1
    assert [(t["id"], t["mac"], t["proven"], t["proven_s"]) for t in a["targets"]] == \
        [(t["id"], t["mac"], t["proven"], t["proven_s"]) for t in b["targets"]]
    p = subprocess.run([sys.executable, "-m", "wi2sar", "mission", "--scenario", str(sc_path), "--radio", "pcap",
                        "--out", str(tmp_path / "c")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0 and "--from" in p.stderr


def test_frame_source_over_any_event_stream():
    """The common part: the first event is mission zero unless an epoch is given; events without a NIC dropped."""
    evs = [_ev("A", 50.0), _ev(None, 50.1), _ev("B", 50.3)]
    src = FrameSource(evs, ["A", "B"], {})
    src.zero(2.0)
    assert [(c.nic, round(c.t_s, 9)) for c in src.step(0.0, 2.2, None)] == [("A", 2.0)]
    assert [(c.nic, round(c.t_s, 9)) for c in src.step(2.2, 9.0, None)] == [("B", 2.3)]
    assert src.counters["capture_unmapped"] == 1 and src.poll() == [] and src.hostapd_events() == []


# runs inside a network namespace: the recording is sent onto veth wires at mission pace while the mission loop (the
# built-in vehicle, paced at real time) reads the other ends through LiveCapture (kernel timestamps) and LiveSource
_LIVE_OVER_VETH = """
import json, socket, sys, threading, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from wi2sar.mission.loop import run_mission
from wi2sar.mission.sources import LiveSource
from wi2sar.runtime.capture import LiveCapture
from wi2sar.runtime.pcap import interfaces, read_frames
from wi2sar.sim.scenario import load_scenario

scen, rec, out, nics = sys.argv[2], Path(sys.argv[3]), sys.argv[4], json.loads(sys.argv[5])
cap = LiveCapture({f"rx{k}": n for k, n in enumerate(nics)}, parser=None)
frames = sorted((r.t_s, k, r.data) for k, n in enumerate(nics) for r in read_frames(rec / f"{n}.pcapng"))
tx = []
for k in range(len(nics)):
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW)
    s.bind((f"tx{k}", 0))
    tx.append(s)
sent = [0]

def send(wall0):
    for t, k, data in frames:
        time.sleep(max(wall0 + t - time.time(), 0.0))
        try:
            tx[k].send(data)
            sent[0] += 1
        except OSError:  # a runt (an injected malformed frame shorter than an Ethernet header)
            pass

class Wired(LiveSource):
    def zero(self, mission_t_s):
        super().zero(mission_t_s)
        threading.Thread(target=send, args=(time.time() - mission_t_s,), daemon=True).start()

src = Wired(cap, nics, {n: interfaces(rec / f"{n}.pcapng")[0].mac for n in nics},
            interfaces={n: f"rx{k}" for k, n in enumerate(nics)})
res = run_mission(load_scenario(scen), out, seed=4, progress=False, write_pictures=False, radio=src, speed=1.0)
src.close()
print(json.dumps({"res": res, "sent": sent[0], "recorded": len(frames), "stamps": cap.stamps}))
"""


@pytest.mark.slow
def test_live_path_end_to_end_over_real_sockets(root, tmp_path):
    """The live radio path on real frames: a simulated mission's recording sent over five veth pairs (in their own
    network namespace) at mission pace, read by LiveCapture with kernel timestamps and LiveSource, into the mission
    loop at real time: the same target proven at the same time, then located."""
    import shutil
    import uuid

    from wi2sar.mission.loop import run_mission

    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs root and iproute2")
    sc = _scenario(root, tmp_path)
    a = run_mission(sc, tmp_path / "a", seed=4, progress=False, write_pictures=False)
    nics = json.loads((tmp_path / "a" / "mission.jsonl").read_text().splitlines()[0])["nics"]
    ns = f"wi2sar-e{uuid.uuid4().hex[:6]}"
    cmds = [["ip", "netns", "add", ns], ["ip", "-n", ns, "link", "set", "lo", "up"]]
    for k in range(len(nics)):
        cmds += [["ip", "-n", ns, "link", "add", f"tx{k}", "type", "veth", "peer", "name", f"rx{k}"],
                 ["ip", "netns", "exec", ns, "sysctl", "-qw", f"net.ipv6.conf.tx{k}.disable_ipv6=1",
                  f"net.ipv6.conf.rx{k}.disable_ipv6=1"],
                 ["ip", "-n", ns, "link", "set", f"tx{k}", "up"], ["ip", "-n", ns, "link", "set", f"rx{k}", "up"]]
    try:
        for c in cmds:
            p = subprocess.run(c, capture_output=True, text=True)
            if p.returncode:
                pytest.skip(f"{' '.join(c)}: {p.stderr.strip()}")
        p = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", _LIVE_OVER_VETH, str(root),
                            str(tmp_path / "s.toml"), str(tmp_path / "a" / "nic"), str(tmp_path / "live"),
                            json.dumps(nics)], capture_output=True, text=True, timeout=900)
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    assert p.returncode == 0, p.stderr[-3000:]
    live = json.loads(p.stdout.strip().splitlines()[-1])
    got = live["stamps"]["kernel"]
    assert live["stamps"]["host"] == live["stamps"]["tsft"] == 0 and got >= 0.98 * live["recorded"]
    assert live["res"]["counters"]["capture_events"] == got
    (ta,) = a["targets"]
    (tl,) = live["res"]["targets"]  # no truth on a live source: scored as "unknown", its MAC is the victim's
    assert tl["mac"] == ta["mac"] and abs(tl["proven_s"] - ta["proven_s"]) < 0.25
    assert tl["located_s"] is not None and abs(tl["located_s"] - ta["located_s"]) <= 2.0
