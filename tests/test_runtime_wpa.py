"""WPA2 key hierarchy against IEEE 802.11-2016 Annex J / RFC 6070 vectors, and M2 verification on real captures."""

import hashlib
import json

import pytest

from wi2sar.runtime import wpa
from wi2sar.runtime.eapol import parse_key
from wi2sar.runtime.handshake import HandshakeTracker, capture_frames, key_observations, pmkid_matches, verify

# IEEE 802.11-2016 J.7.1 nonces (note the BCD-style skips in the byte sequence)
ANONCE = bytes.fromhex("e0e1e2e3e4e5e6e7e8e9f0f1f2f3f4f5f6f7f8f9fafbfcfdfeff000102030405")
SNONCE = bytes.fromhex("c0c1c2c3c4c5c6c7c8c9d0d1d2d3d4d5d6d7d8d9dadbdcdddedfe0e1e2e3e4e5")


def test_rfc6070_pbkdf2():
    assert hashlib.pbkdf2_hmac("sha1", b"password", b"salt", 4096, 20).hex() == \
        "4b007901b765489abead49d926f721d065a429c1"


@pytest.mark.parametrize("pw, ssid, psk", [
    ("password", "IEEE", "f42c6fc52df0ebef9ebb4b90b38a5f902e83fe1b135a70e23aed762e9710a12e"),
    ("ThisIsAPassword", "ThisIsASSID", "0dc0d6eb90555ed6419756b9a15ec3e3209b63df707dd508d14581f8982721af"),
])
def test_ieee_j4_psk(pw, ssid, psk):
    assert wpa.pmk(pw, ssid.encode()).hex() == psk


def test_ieee_j71_ptk():
    pmk = bytes.fromhex("0dc0d6eb90555ed6419756b9a15ec3e3209b63df707dd508d14581f8982721af")
    aa, spa = bytes.fromhex("a0a1a1a3a4a5"), bytes.fromhex("b0b1b2b3b4b5")
    for args in ((aa, spa, ANONCE, SNONCE), (spa, aa, SNONCE, ANONCE)):  # order-independent by min/max
        ptk = wpa.ptk(pmk, *args)
        assert ptk[:16].hex() == "379f9852d0199236b94e407ce4c00ec8"
        assert ptk[16:32].hex() == "47c9edc01c2c6e5b4910caddfb3e51a7"
        assert ptk[32:48].hex() == "b2360c79e9710fdd58bea93deaf06599"


def test_aircrack_wpa2_mic(captures):
    obs = key_observations(capture_frames(captures / "aircrack-ng" / "wpa2.eapol.cap"))
    m1 = next(o for o in obs if o.key.message == 1)
    m2 = next(o for o in obs if o.key.message == 2)
    ptk = wpa.ptk(wpa.pmk("12345678", b"Harkonen"), m1.src, m2.src, m1.key.nonce, m2.key.nonce)
    got = wpa.mic(wpa.kck(ptk), m2.key.mic_zeroed(), m2.key.descriptor_version)
    assert got.hex() == "d5355382b8a9b806dcaf99cdaf564eb6" == m2.key.mic.hex()
    assert [o.key.message for o in obs] == [1, 2, 3, 4]


def _manifest(captures):
    return [e for e in json.loads((captures / "MANIFEST.json").read_text()) if e.get("passphrase")]


def test_every_capture_with_known_passphrase(captures):
    entries = _manifest(captures)
    assert len(entries) >= 8
    versions = set()
    for e in entries:
        obs = key_observations(capture_frames(captures / e["file"]))
        versions |= {o.key.descriptor_version for o in obs}
        good = verify(obs, e["ssid"].encode(), e["passphrase"])
        bad = verify(obs, e["ssid"].encode(), e["passphrase"] + "0")
        wrong_ssid = verify(obs, (e["ssid"] + "x").encode(), e["passphrase"])
        assert good and all(r.method == "m2-mic" for r in good), e["file"]
        assert not any(r.verified for r in bad + wrong_ssid), e["file"]
        if "unknown PSK" in e.get("note", ""):  # test1.pcap: the M2s belong to another network
            assert not any(r.verified for r in good)
            assert any(b == "28:10:7b:94:bb:29" and ok for b, _s, ok in pmkid_matches(obs, e["ssid"], e["passphrase"]))
        else:
            assert all(r.verified for r in good), e["file"]
    assert {1, 2} <= versions  # WPA1/HMAC-MD5 (wpa.cap) and WPA2/HMAC-SHA1


def test_tracker_streams_proof(captures):
    frames = capture_frames(captures / "aircrack-ng" / "zn2i.pcap")
    tr = HandshakeTracker({b"other": wpa.pmk("nope-nope", b"other"), b"dlink": wpa.pmk("12345678", b"dlink")})
    proofs = [p for t, f in frames for p in tr.push(t, f)]
    assert [(p.sta.hex(":"), p.bssid.hex(":"), p.ssid) for p in proofs] == [
        ("00:11:22:33:44:57", "00:06:4f:12:34:56", b"dlink")]
    tr2 = HandshakeTracker({b"dlink": wpa.pmk("12345679", b"dlink")})
    assert not [p for t, f in frames for p in tr2.push(t, f)] and tr2.counters["mismatch"] == 1


def test_truncated_eapol_rejected(captures):
    from wi2sar.runtime.frame import MalformedFrame

    obs = key_observations(capture_frames(captures / "aircrack-ng" / "wpa2.eapol.cap"))
    raw = obs[1].key.raw
    for cut in (0, 3, 50, 98, len(raw) - 1):
        with pytest.raises(MalformedFrame):
            parse_key(raw[:cut])
