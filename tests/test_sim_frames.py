"""Simulated capture bytes: parsed by the runtime's parser and by scapy; real WPA2 handshakes; bystanders."""

import hashlib
import hmac

import numpy as np
import pytest

from wi2sar.array import load_layout
from wi2sar.runtime.frame import MalformedFrame
from wi2sar.runtime.handshake import HandshakeTracker
from wi2sar.runtime.radiotap import parse_frame
from wi2sar.runtime.wpa import pmk as runtime_pmk
from wi2sar.sim import frames as F
from wi2sar.sim.devices import SCAN_MEDIAN_S, Station
from wi2sar.sim.scenario import load_scenario
from wi2sar.sim.world import Pose, RadioWorld

STA = F.mac_bytes("02:11:22:33:44:55")
AP = F.mac_bytes("02:57:32:53:41:10")


def test_radiotap_per_chain_parsed_by_runtime_and_scapy():
    from scapy.layers.dot11 import Dot11, RadioTap

    data = F.radiotap(1_234_567, 5745, [-61, -128, -70]) + F.data_frame(STA, AP, 1234, b"\xaa" * 20)
    fr = parse_frame(data)
    assert fr.freq_mhz == 5745 and fr.seq == 1234 and fr.ta == STA and fr.ra == AP
    assert fr.signal_dbm == -61
    got = {a: d for a, d in fr.chains if d > -128}
    assert got == {0: -61, 2: -70}
    sp = RadioTap(data)
    assert sp.dBm_AntSignal == -61 and sp.ChannelFrequency == 5745 and sp.mac_timestamp == 1_234_567
    assert sp[Dot11].addr2 == F.mac_str(STA) and sp[Dot11].SC >> 4 == 1234


def test_malformed_frames_raise_the_typed_error():
    rng = np.random.default_rng(0)
    for kind in range(3):
        with pytest.raises(MalformedFrame):
            parse_frame(F.malformed(rng, kind))


def _independent_mic(passphrase, ssid, aa, spa, anonce, snonce, eapol):
    pmk = hashlib.pbkdf2_hmac("sha1", passphrase.encode(), ssid.encode(), 4096, 32)
    data = min(aa, spa) + max(aa, spa) + min(anonce, snonce) + max(anonce, snonce)
    ptk = b"".join(hmac.new(pmk, b"Pairwise key expansion\x00" + data + bytes([i]), hashlib.sha1).digest()
                   for i in range(4))
    zeroed = eapol[:81] + b"\x00" * 16 + eapol[97:]
    return hmac.new(ptk[:16], zeroed, hashlib.sha1).digest()[:16]


def test_handshake_m2_mic_is_valid_for_the_passphrase_only():
    an, sn = bytes(range(32)), bytes(range(32, 64))
    hs = F.handshake_frames("simulated-psk", "HomeNet", AP, STA, an, sn)
    assert hs["M2"][81:97] == _independent_mic("simulated-psk", "HomeNet", AP, STA, an, sn, hs["M2"])
    assert hs["M2"][81:97] != _independent_mic("wrong-psk-123", "HomeNet", AP, STA, an, sn, hs["M2"])


@pytest.fixture(scope="module")
def forest(root):
    sc = load_scenario(root / "design" / "scenarios" / "paper-forest-trial.toml")
    return sc, load_layout(sc.resolve(sc.drone.layout))


def _fly(world, pos_fn, t_end, dt=0.1):
    caps = []
    for k in range(int(t_end / dt)):
        t = k * dt
        caps += world.step(t, t + dt, Pose(pos_fn(t), np.eye(3)))
    return caps


def test_world_frames_prove_the_victim_and_never_a_bystander(forest):
    import dataclasses

    from wi2sar.sim.scenario import Bystander

    sc, lay = forest
    sc = dataclasses.replace(sc, bystanders=(Bystander(name="b", ssid="Other", east_m=-55.0, north_m=-50.0,
                                                        count=3),))
    w = RadioWorld(sc, lay, seed=3)
    victim = w.stations[0]
    over = victim.pos_ned + np.array([20.0, 0.0, -40.0])
    caps = _fly(w, lambda t: over, 200.0)
    net = sc.networks[0]
    good = HandshakeTracker({net.ssid.encode(): runtime_pmk(net.passphrase, net.ssid)})
    bad = HandshakeTracker({net.ssid.encode(): runtime_pmk("not-the-passphrase", net.ssid)})
    proofs, mismatches, tas = [], 0, set()
    for c in caps:
        fr = parse_frame(c.data)
        tas.add(fr.ta)
        proofs += good.push(c.t_s, fr)
        bad.push(c.t_s, fr)
    mismatches = bad.counters["mismatch"]
    assert proofs and {p.sta for p in proofs} == {victim.mac}
    assert mismatches >= 1 and not bad.counters["verified"]
    assert all(s.mac in tas for s in w.stations[1:])  # bystanders were heard, but never proven
    # chains of each NIC are the layout's antennas of that NIC: at most 2 per frame here
    assert max(len(parse_frame(c.data).chains) for c in caps) == 2


def test_disconnect_and_reconnect_with_backoff(forest):
    sc, lay = forest
    w = RadioWorld(sc, lay, seed=5)
    v = w.stations[0]
    near = v.pos_ned + np.array([10.0, 0.0, -40.0])
    far = v.pos_ned + np.array([3000.0, 0.0, -40.0])
    _fly(w, lambda t: near if (t < 120 or t > 200) else far, 400.0)
    kinds = [e.split(" ")[0] for _, e in v.events]
    assert kinds.count("associated") >= 2 and "disconnected" in kinds
    t_disc = next(t for t, e in v.events if e.startswith("disconnected"))
    t_re = next(t for t, e in v.events if e.startswith("associated") and t > 200)
    assert 120 < t_disc < 135
    assert t_re - 200 <= SCAN_MEDIAN_S["idle"] + 1.0  # back-off 1, 2, 4 .. s, capped at the mode's median


@pytest.mark.parametrize("mode", ["active", "idle", "power-saving"])
def test_scan_interval_medians_are_the_papers(mode):
    st = Station("x", STA, np.zeros(3), 15.0, mode, "s", "p" * 8, rng=np.random.default_rng(7))
    draws = [st._scan_interval() for _ in range(4000)]
    assert np.median(draws) == pytest.approx(SCAN_MEDIAN_S[mode], rel=0.05)


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_precomputed_radiotap_header_is_the_packed_header(n):
    """The world's fast path (fixed prefix + signal fields computed for a block) is radiotap() byte for byte,
    and the runtime parses it to the same chains."""
    rng = np.random.default_rng(n)
    chains = rng.integers(-128, 1, size=(50, n)) if n else np.zeros((50, 0), int)
    head, pre = F.radiotap_prefix(n)
    tails = F.signal_tails(chains) if n else np.zeros((50, 0), np.int8)
    for k in range(50):
        t_us, freq = int(rng.integers(0, 2**40)), int(rng.choice([2437, 5745]))
        fast = head + pre.pack(t_us, 0x10, freq, F.channel_flags(freq)) + tails[k].tobytes()
        assert fast == F.radiotap(t_us, freq, chains[k].tolist())
        fr = parse_frame(fast + F.data_frame(STA, AP, 7, b"\x00" * 8))
        assert [d for _, d in fr.chains] == [c for c in chains[k].tolist() if c != -128]
