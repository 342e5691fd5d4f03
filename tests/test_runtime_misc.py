"""Radio check, target registry, records (ring + log replay), onboard config, live capture loop on loopback."""

import json
import os
import socket

import pytest

from wi2sar.array.layout import load_layout
from wi2sar.errors import UserError
from wi2sar.runtime.capture import LiveCapture, Source, replay
from wi2sar.runtime.hostapd import check_config, parse_event
from wi2sar.runtime.onboard import load_onboard
from wi2sar.runtime.pcap import read_frames
from wi2sar.runtime.radiocheck import ap_problems, parse_iw_dev, parse_iw_list, parse_iw_reg
from wi2sar.runtime.radiotap import parse_frame
from wi2sar.runtime.records import PcapngRing, SnapshotLog, read_log
from wi2sar.runtime.targets import TargetRegistry

DATA = os.path.join(os.path.dirname(__file__), "data")


def test_radio_check_flags_no_ir_and_missing_modes():
    phys = parse_iw_list(open(os.path.join(DATA, "iw-list-ax200.txt")).read())
    assert sorted(phys) == ["phy0", "phy1", "phy2"]
    assert {"AP", "monitor"} <= phys["phy0"].modes and phys["phy0"].channels[36] == (5180, {"no ir"})
    assert ap_problems(phys, 6) == {"phy2": "no AP interface mode"}
    p36 = ap_problems(phys, 36)
    assert "no-IR" in p36["phy0"] and "phy1" not in p36
    assert "radar" in ap_problems(phys, 52)["phy1"] and "no-IR" in ap_problems(phys, 52)["phy0"]
    assert "disabled" in ap_problems(phys, 14)["phy0"]
    assert "not supported" in ap_problems(phys, 11)["phy1"]
    reg = parse_iw_reg(open(os.path.join(DATA, "iw-reg-get.txt")).read())
    assert reg == {"global": "US", "phy0": "00"}
    assert parse_iw_dev("phy#1\n\tInterface wlan1\n\t\ttype AP\nphy#0\n\tInterface wlan0\n") == \
        {"wlan1": "phy1", "wlan0": "phy0"}


def test_registry_from_hostapd_events():
    reg = TargetRegistry((b"home",))
    mac = bytes.fromhex("02aabbccddee")
    assert reg.on_event(parse_event("<3>AP-STA-POSSIBLE-PSK-MISMATCH 02:aa:bb:cc:dd:ee"), b"home", 1.0) is None
    assert not reg.is_target(mac) and reg.mismatches[mac] == 1
    t = reg.on_event(parse_event("<3>EAPOL-4WAY-HS-COMPLETED 02:aa:bb:cc:dd:ee"), b"home", 2.0)
    assert t.method == "hostapd" and reg.is_target(mac) and mac in reg.proven
    reg.heard(mac, 3.0)
    reg.heard(mac, 4.0, 2)
    assert (t.first_s, t.last_s, t.packets) == (3.0, 4.0, 3)
    reg.heard(bytes(6), 5.0)  # strangers are not tracked
    assert len(reg.to_json()) == 1 and reg.to_json()[0]["mac"] == "02:aa:bb:cc:dd:ee"


def test_ring_and_log_replay(tmp_path, captures):
    recs = [r for r in read_frames(captures / "aircrack-ng" / "test1.pcap") if r.linktype == 127][:120]
    with PcapngRing(tmp_path / "ring", ["monwlan0", "monwlan1"], max_bytes=4000, max_files=3) as ring:
        for k, r in enumerate(recs):
            ring.write(f"monwlan{k % 2}", r.t_s, r.data)
    files = ring.files()
    assert len(files) == 3
    back = [r for f in files for r in read_frames(f)]
    assert 0 < len(back) < len(recs)
    tail = recs[-len(back):]
    for a, b in zip(back, tail, strict=True):
        assert a.data == b.data and abs(a.t_s - b.t_s) < 1e-6 and a.linktype == 127
        assert parse_frame(a.data) == parse_frame(b.data)
    # a tick's frames written at once roll over at the same frames: the same files, byte for byte
    with PcapngRing(tmp_path / "ring2", ["monwlan0", "monwlan1"], max_bytes=4000, max_files=3) as ring2:
        frames = [(f"monwlan{k % 2}", r.t_s, r.data) for k, r in enumerate(recs)]
        for k in range(0, len(frames), 7):
            ring2.write_many(frames[k:k + 7])
    assert [f.name for f in ring2.files()] == [f.name for f in files]
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(ring2.files(), files, strict=True))
    evs = list(replay([Source(f, None) for f in files], {"monwlan0": "A", "monwlan1": "B"}))
    assert [e.nic_id for e in evs] == [f"{'AB'[k % 2]}" for k in range(len(recs) - len(back), len(recs))]
    log = SnapshotLog(tmp_path / "s.jsonl")
    log.append({"a": 1})
    log.close()
    log = SnapshotLog(tmp_path / "s.jsonl")
    log.append({"a": 2})
    log.close()
    assert read_log(tmp_path / "s.jsonl") == [{"a": 1}, {"a": 2}]


def test_buffered_log_writes_every_line_in_order_and_appends(tmp_path, monkeypatch):
    import numpy as np

    from wi2sar.runtime import records

    clock = [0.0]
    monkeypatch.setattr(records.time, "monotonic", lambda: clock[0])
    path = tmp_path / "b.jsonl"
    log = SnapshotLog(path, flush_s=0.25)
    log.append({"k": 0, "v": float("nan"), "a": np.arange(2, dtype=np.int16), "b": b"ssid\x00"})
    log.append({"k": 1})
    assert path.read_text() == ""  # gathered: nothing written before flush_s has passed
    clock[0] = 0.3
    log.append({"k": 2})  # flush_s passed: the three lines go out together
    assert [r["k"] for r in read_log(path)] == [0, 1, 2]
    log.append({"k": 3})
    log.close()  # closing writes what is left
    rows = read_log(path)
    assert [r["k"] for r in rows] == [0, 1, 2, 3]
    assert rows[0] == {"k": 0, "v": None, "a": [0, 1], "b": "ssid"}  # strict JSON: NaN as null, bytes as text
    log = SnapshotLog(path)  # unbuffered (a real flight): written at once, after the earlier lines
    log.append({"k": 4})
    assert [r["k"] for r in read_log(path)] == [0, 1, 2, 3, 4]
    log.close()


def test_replay_at_recorded_speed_sleeps(captures):
    now = [0.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    evs = list(replay([Source(captures / "aircrack-ng" / "zn2i.pcap", None)], speed=2.0, sleep=sleep,
                      clock=lambda: now[0]))
    span = evs[-1].t_s - evs[0].t_s
    assert len(evs) == 12 and span > 0 and sum(slept) == pytest.approx(span / 2)


def test_onboard_example_matches_layout(root, tmp_path):
    ob = load_onboard(root / "runtime" / "onboard.toml")
    layout = load_layout(root / "lenses" / "layouts" / "paper-2024.json")
    pos = ob.nic_map.antenna_positions(layout)
    assert sorted(p for d in pos.values() for p in d.values()) == list(range(layout.n))
    assert ob.channel == 6 and ob.networks[0].ssid
    text = (root / "runtime" / "onboard.toml").read_text()
    assert "channel = 6 " in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace("channel = 6 ", "channel = 400 "))
    with pytest.raises(UserError, match=r"\[radio\] channel"):
        load_onboard(p)


@pytest.mark.skipif(not os.path.exists("/usr/sbin/hostapd"), reason="hostapd not installed")
def test_example_hostapd_config_is_accepted(root):
    res = check_config(root / "runtime" / "hostapd.example.conf")
    assert res.errors == [] and res.reached_driver, res.output


def test_live_loop_counts_malformed_on_loopback():
    try:
        cap = LiveCapture({"lo": "LO"})
    except UserError as exc:
        pytest.skip(str(exc))
    with cap:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(b"wi2sar-loopback-test", ("127.0.0.1", 9))  # loopback only
        tx.close()
        evs = []
        for ev in cap.events(duration_s=1.0):
            evs.append(ev)
            if b"wi2sar-loopback-test" in ev.data:
                break
    mine = [e for e in evs if b"wi2sar-loopback-test" in e.data]
    assert mine and mine[0].frame is None and mine[0].error and mine[0].nic_id == "LO"
    assert cap.malformed >= 1 and json.dumps(cap.counts)


def test_onboard_lens_mount_reaches_the_direction_finder(root, tmp_path):
    """[lens] mount_rotation_deg of the onboard config becomes the live mission's lens mount: the estimator built
    from it turns the same readings by the mount's yaw; a bad mount is a one-line error naming the key."""
    import math

    import numpy as np

    from wi2sar.doa import DirectionFinder
    from wi2sar.mission.estimation import load_beam
    from wi2sar.mission.live import live_scenario
    from wi2sar.sim.scenario import load_scenario

    text = (root / "runtime" / "onboard.toml").read_text()
    cfg = tmp_path / "ob.toml"
    cfg.write_text(text.replace("mount_rotation_deg = [0.0, 0.0, 0.0]", "mount_rotation_deg = [0.0, 0.0, 30.0]")
                   .replace("/opt/wi2sar/lenses/layouts/paper-2024.json", str(root / "lenses/layouts/paper-2024.json")))
    ob = load_onboard(cfg)
    assert ob.mount_rotation_deg == (0.0, 0.0, 30.0)
    plan = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    sc = live_scenario(plan, ob, [("Net", "pw-not-logged-123")])
    assert sc.drone.mount_rotation_deg == (0.0, 0.0, 30.0)
    template, _ = load_beam(sc.resolve(sc.drone.template))
    layout = load_layout(sc.resolve(sc.drone.layout))
    rss = np.linspace(-60.0, -80.0, layout.n)
    mounted = DirectionFinder(template, layout, mount_rotation=sc.drone.mount_rotation())
    plain = DirectionFinder(template, layout)
    (a1, _, _), (a0, _, _) = (f.estimate(rss) for f in (mounted, plain))
    # yaw +30 deg turns the lens clockwise seen from above: the body azimuth (counter-clockwise) drops by 30 deg
    assert math.isfinite(float(a1)) and (float(a0) - float(a1)) % 360.0 == pytest.approx(30.0, abs=0.5)
    cfg.write_text(text.replace("mount_rotation_deg = [0.0, 0.0, 0.0]", "mount_rotation_deg = [0.0, 0.0]"))
    with pytest.raises(UserError, match=r"\[lens\] mount_rotation_deg"):
        load_onboard(cfg)
