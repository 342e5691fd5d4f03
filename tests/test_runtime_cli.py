"""The checked CLI contract: capture read/snapshots, handshake, ap config, wipe (via the real entry point)."""

import json
import stat

import pytest

from wi2sar.cli.main import main
from wi2sar.runtime import pcap
from wi2sar.runtime.hostapd import check_config
from wi2sar.runtime.radiotap import encode_header, parse_frame

PASS = "correct horse battery staple"


def _run(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_capture_read_jsonl_matches_truth(capsys, captures):
    files = sorted(str(p)[: -len(".truth.jsonl")] for p in captures.glob("*/*.truth.jsonl"))
    rc, out, _ = _run(capsys, ["capture", "read", *files, "--jsonl"])
    assert rc == 0
    rows = [json.loads(line) for line in out.splitlines()]
    truth = [json.loads(line) for f in files for line in open(f + ".truth.jsonl")]
    assert len(rows) == len(truth)
    for r, t in zip(rows, truth, strict=True):
        assert r["frame"] == t["frame"]
        if t["subtype"] is None:
            assert "error" in r
            continue
        assert (r["ta"], r["seq"], r["freq_mhz"], r["signal_dbm"], r["chains"]) == \
            (t["ta"], t["seq"], t["freq"], t["ns0_signal"], t["chains"])


def test_handshake_cli(capsys, captures, tmp_path):
    psk = tmp_path / "psk"
    psk.write_text("12345678\n")
    rc, out, err = _run(capsys, ["handshake", str(captures / "aircrack-ng" / "zn2i.pcap"), "--ssid", "dlink",
                                 "--passphrase-file", str(psk), "--json"])
    res = json.loads(out)
    assert rc == 0 and [(r["bssid"], r["sta"], r["verified"], r["method"]) for r in res] == [
        ("00:06:4f:12:34:56", "00:11:22:33:44:57", True, "m2-mic")]
    psk.write_text("12345679\n")
    rc, out, err = _run(capsys, ["handshake", str(captures / "aircrack-ng" / "zn2i.pcap"), "--ssid", "dlink",
                                 "--passphrase-file", str(psk), "--json"])
    assert [r["verified"] for r in json.loads(out)] == [False] and "12345679" not in out + err


def test_ap_config_and_wipe(capsys, tmp_path):
    psk = tmp_path / "psk"
    psk.write_text(PASS + "\n")
    psk.chmod(0o600)
    out_dir = tmp_path / "ap"
    rc, out, err = _run(capsys, ["ap", "config", "--ssid", "Family Home", "--passphrase-file", str(psk),
                                 "--interfaces", "wlan0,wlan1,wlan2,wlan3,wlan4", "--channel", "11", "--sae",
                                 "--out", str(out_dir), "--json"])
    assert rc == 0 and PASS not in out + err
    res = json.loads(out)
    assert len(res["configs"]) == 5
    for c in res["configs"]:
        assert stat.S_IMODE((out_dir / c.split("/")[-1]).stat().st_mode) == 0o600
        assert check_config(c).errors == []
    script = (out_dir / "monitor-interfaces.sh").read_text()
    assert "iw dev wlan4 interface add monwlan4 type monitor" in script
    rc, out, err = _run(capsys, ["ap", "run", str(out_dir), "--dry-run"])
    assert rc == 0 and "hostapd-wlan0.conf" in out and PASS not in out + err
    rc, out, _ = _run(capsys, ["wipe", str(out_dir), "--passphrase-file", str(psk), "--json"])
    assert rc == 0 and len(json.loads(out)["removed"]) == 6
    assert not list(out_dir.glob("*.conf")) and not psk.exists()


def test_user_errors_are_one_line(capsys, tmp_path):
    psk = tmp_path / "psk"
    psk.write_text("short\n")
    rc, out, err = _run(capsys, ["ap", "config", "--ssid", "x", "--passphrase-file", str(psk), "--interfaces",
                                 "wlan0", "--channel", "6", "--out", str(tmp_path / "o")])
    assert rc == 2 and err.count("\n") == 1 and "8 to 63" in err and "short" not in err.replace(str(psk), "")
    rc, out, err = _run(capsys, ["capture", "read", str(tmp_path / "nope.pcap")])
    assert rc == 2 and "not found" in err


def test_capture_snapshots_cli(capsys, root, tmp_path):
    nic_ids = ["TR4c", "TR6c", "TR8c", "TRc0", "TR60"]
    (tmp_path / "map.toml").write_text("".join(
        f'[nics.{n}]\nap_interface = "wlan{k}"\nmac = "02:00:00:00:00:0{k}"\n' for k, n in enumerate(nic_ids)))
    ta = bytes.fromhex("02aabbccddee")
    mpdu = lambda seq: b"\x88\x01\x00\x00" + bytes(6) + ta + bytes(6) + (seq << 4).to_bytes(2, "little") + b"\0\0"  # noqa: E731
    recs = []
    for seq in range(20):
        for k, _n in enumerate(nic_ids):
            if seq % 5 == 0 and k == 3:
                continue  # NIC TRc0 misses every fifth MPDU
            recs.append((k, 10.0 + seq * 0.01 + k * 1e-4, encode_header(2437, -40 - k, ((0, -40 - k), (1, -60 - k)))
                         + mpdu(seq)))
    with open(tmp_path / "five.pcapng", "wb") as fh:
        pcap.write_pcapng(fh, [f"monwlan{k}" for k in range(5)], recs)
    assert parse_frame(recs[0][2]).seq == 0
    rc, out, err = _run(capsys, ["capture", "snapshots", "--layout", str(root / "lenses/layouts/paper-2024.json"),
                                 "--nic-map", str(tmp_path / "map.toml"), "--timeout-ms", "5",
                                 str(tmp_path / "five.pcapng")])
    assert rc == 0
    snaps = [json.loads(line) for line in out.splitlines()]
    assert [s["seq"] for s in snaps] == list(range(20))
    tags = json.loads((root / "lenses/layouts/paper-2024.json").read_text())["antennas"]
    for s in snaps:
        assert s["complete"] == (s["seq"] % 5 != 0)
        for a, v in zip(tags, s["rss_dbm"], strict=True):
            k = nic_ids.index(a["nic"])
            want = None if (k == 3 and s["seq"] % 5 == 0) else (-40 - k if a["chain"] == 1 else -60 - k)
            assert v == want
    assert json.loads(err.splitlines()[-1])["complete"] == 16


@pytest.mark.parametrize("bad", ["[nics]\n", "nics = 3\n", "[nics.TR4c]\nchains = ['a']\n"])
def test_bad_nic_map(capsys, root, tmp_path, bad):
    (tmp_path / "map.toml").write_text(bad)
    (tmp_path / "x.pcap").write_bytes(pcap.pcap_header())
    rc, _, err = _run(capsys, ["capture", "snapshots", "--layout", str(root / "lenses/layouts/paper-2024.json"),
                               "--nic-map", str(tmp_path / "map.toml"), str(tmp_path / "x.pcap")])
    assert rc == 2 and "map.toml" in err


def test_ap_check_cli(capsys, root):
    iw = str(root / "tests" / "data" / "iw-list-ax200.txt")
    rc, out, _ = _run(capsys, ["ap", "check", "--channel", "36", "--iw-list", iw, "--json"])
    res = json.loads(out)
    assert rc == 1 and sorted(res["cannot_ap"]) == ["phy0", "phy2"] and "no-IR" in res["cannot_ap"]["phy0"]
    rc, out, _ = _run(capsys, ["ap", "check", "--channel", "6", "--iw-list", iw, "--json"])
    assert rc == 1 and list(json.loads(out)["cannot_ap"]) == ["phy2"]
