"""Generated hostapd configs checked by Debian's hostapd itself; control interface and supervisor against it."""

import os
import shutil
import stat
import subprocess
import time

import pytest

from wi2sar.errors import UserError
from wi2sar.runtime.hostapd import (
    ApSpec,
    CtrlClient,
    Supervisor,
    check_config,
    parse_event,
    render_config,
    write_configs,
)
from wi2sar.runtime.secrets import Secret, is_private, read_passphrase, wipe

HOSTAPD = shutil.which("hostapd") or "/usr/sbin/hostapd"
needs_hostapd = pytest.mark.skipif(not os.path.exists(HOSTAPD), reason="hostapd not installed")
PASS = "correct horse battery staple"


@needs_hostapd
@pytest.mark.parametrize("channel, sae, country", [(6, False, None), (1, True, "DE"), (36, False, "US"),
                                                   (149, True, "US")])
def test_hostapd_accepts_generated_configs(tmp_path, channel, sae, country):
    spec = ApSpec("Müller's Wi-Fi #2".encode(), channel, sae=sae, country=country, ctrl_dir=str(tmp_path / "ctrl"))
    paths = write_configs(spec, ["wlan0", "wlan1", "wlan2", "wlan3", "wlan4"], Secret(PASS), tmp_path / "out",
                          {"wlan1": "02:00:00:00:00:11"})
    confs = [p for p in paths if p.suffix == ".conf"]
    assert len(confs) == 5
    for c in confs:
        assert stat.S_IMODE(c.stat().st_mode) == 0o600
        res = check_config(c, HOSTAPD)
        assert res.errors == [] and res.reached_driver, res.output
        assert PASS not in res.output


@needs_hostapd
@pytest.mark.parametrize("bad", ["bogus_item=1", "wpa_key_mgmt=WPA-NOPE", "hw_mode=z"])
def test_the_check_can_fail(tmp_path, bad):
    conf = write_configs(ApSpec(b"net", 6, ctrl_dir=str(tmp_path)), ["wlan0"], Secret(PASS), tmp_path)[0]
    conf.write_text(conf.read_text() + bad + "\n")
    res = check_config(conf, HOSTAPD)
    assert res.errors and not res.reached_driver


def test_config_content_and_errors():
    text = render_config(ApSpec(b"Home", 6, sae=True), "wlan0", Secret(PASS), "02:00:00:00:00:01")
    assert "ssid2=486f6d65" in text and "beacon_int=100" in text and "wpa=2" in text
    assert "wpa_key_mgmt=WPA-PSK SAE" in text and "bssid=02:00:00:00:00:01" in text
    with pytest.raises(UserError, match="channel"):
        render_config(ApSpec(b"Home", 15), "wlan0", Secret(PASS))
    assert PASS not in repr(Secret(PASS)) and PASS not in str(Secret(PASS))


def test_passphrase_file_rules(tmp_path):
    p = tmp_path / "psk"
    p.write_text("short\n")
    with pytest.raises(UserError) as exc:
        read_passphrase(p)
    assert "short" not in str(exc.value)
    p.write_text(PASS + "\n")
    assert read_passphrase(p).reveal() == PASS


def _none_conf(tmp_path, name="wi2sartest0"):
    d = tmp_path / "ctrl"
    conf = tmp_path / f"{name}.conf"
    conf.write_text(f"interface={name}\ndriver=none\nctrl_interface={d}\nssid=x\n")
    return conf, d / name


def _wait_for(path, timeout_s=5.0):
    t0 = time.monotonic()
    while not path.exists():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.05)


@needs_hostapd
def test_ctrl_client_against_real_hostapd(tmp_path):
    conf, sock = _none_conf(tmp_path)
    p = subprocess.Popen([HOSTAPD, str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(sock)
        with CtrlClient(sock) as c:
            assert c.request("PING").strip() == "PONG"
            c.attach()
            assert "state=ENABLED" in c.request("STATUS")
    finally:
        p.terminate()
        p.wait(5)


@needs_hostapd
def test_event_watcher_sees_real_hostapd_events(tmp_path):
    from wi2sar.runtime.hostapd import EventWatcher

    conf, sock = _none_conf(tmp_path, "wi2sartest2")
    p = subprocess.Popen([HOSTAPD, str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    w = EventWatcher(sock.parent, ["wi2sartest2"])
    try:
        _wait_for(sock)
        assert w.poll(0.1) == [] and "wi2sartest2" in w.clients
        p.terminate()
        p.wait(5)
        events = [ev.name for _i, ev in w.poll(0.5)]
        assert "CTRL-EVENT-TERMINATING" in events or "AP-DISABLED" in events, events
    finally:
        w.close()
        if p.poll() is None:
            p.kill()


@needs_hostapd
def test_supervisor_restarts_and_tears_down(tmp_path):
    conf, sock = _none_conf(tmp_path, "wi2sartest1")
    sup = Supervisor([conf], hostapd=HOSTAPD)
    with sup:
        _wait_for(sock)
        first = sup.procs[conf]
        first.kill()
        first.wait(5)
        assert sup.poll() == [conf] and sup.procs[conf].pid != first.pid
        _wait_for(sock)
    assert sup.procs == {} and first.poll() is not None
    assert Supervisor([conf], dry_run=True).start()[0].endswith(str(conf))


def test_parse_events():
    ev = parse_event("<3>AP-STA-CONNECTED 02:aa:bb:cc:dd:ee")
    assert ev.level == 3 and ev.name == "AP-STA-CONNECTED" and ev.mac == "02:aa:bb:cc:dd:ee"
    assert parse_event("<3>AP-STA-POSSIBLE-PSK-MISMATCH 02:AA:BB:CC:DD:EE").mac == "02:aa:bb:cc:dd:ee"
    assert parse_event("<2>EAPOL-4WAY-HS-COMPLETED 02:aa:bb:cc:dd:ee").name == "EAPOL-4WAY-HS-COMPLETED"


def test_wipe_removes_registered_secrets(tmp_path):
    paths = write_configs(ApSpec(b"net", 6), ["wlan0", "wlan1"], Secret(PASS), tmp_path)
    keep = tmp_path / "notes.txt"
    keep.write_text("x")
    assert all(is_private(p) for p in paths if p.suffix == ".conf")
    gone = wipe(tmp_path)
    assert sorted(gone) == sorted(p for p in paths if p.suffix == ".conf")
    assert keep.exists() and not any(p.exists() for p in gone)
