"""Radiotap/802.11 parser against tshark truth on real captures, malformed input, and a fuzz test."""

import json
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wi2sar.runtime.decode import decode
from wi2sar.runtime.frame import MalformedFrame, mac_str
from wi2sar.runtime.pcap import read_frames
from wi2sar.runtime.radiotap import encode_header, parse_frame, parse_header

KEYS = ("ta", "seq", "freq", "subtype", "ns0_signal", "chains")


def _truth_files(captures):
    return sorted(captures.glob("*/*.truth.jsonl"))


def _as_truth(f):
    return {"ta": mac_str(f.ta), "seq": f.seq, "freq": f.freq_mhz, "subtype": f"0x{f.type_subtype:04x}",
            "ns0_signal": f.signal_dbm, "chains": [list(c) for c in f.chains]}


def test_every_frame_matches_tshark(captures):
    checked = malformed = multiword = three_chain = 0
    for tf in _truth_files(captures):
        truth = [json.loads(line) for line in tf.read_text().splitlines() if line.strip()]
        recs = list(read_frames(str(tf)[: -len(".truth.jsonl")]))
        assert len(recs) == len(truth), tf.name
        for rec, t in zip(recs, truth, strict=True):
            if t["subtype"] is None:  # tshark could not dissect it: we must reject it
                with pytest.raises(MalformedFrame):
                    decode(rec.data, rec.linktype)
                malformed += 1
                continue
            f = decode(rec.data, rec.linktype)
            assert _as_truth(f) == {k: t[k] for k in KEYS}, (tf.name, t["frame"])
            if rec.linktype == 127:
                words = parse_header(rec.data).present_words
                assert [f"0x{w:08x}" for w in words] == t["present_words"], (tf.name, t["frame"])
            checked += 1
            multiword += len(t["present_words"]) > 1
            three_chain += len(t["chains"]) == 3
    assert checked > 500 and malformed >= 1 and multiword > 300 and three_chain >= 1


def test_truncations_of_real_frames_never_escape(captures):
    recs = [r for r in read_frames(captures / "aircrack-ng" / "test1.pcap")][:40]
    for r in recs:
        for cut in range(0, len(r.data), 3):
            try:
                parse_frame(r.data[:cut])
            except MalformedFrame:
                pass


@pytest.mark.parametrize("buf, why", [
    (b"", "truncated"), (b"\x00\x00\x08", "truncated"), (b"\x01\x00\x08\x00\x00\x00\x00\x00" + b"\0" * 30, "version"),
    (b"\x00\x00\x40\x00\x00\x00\x00\x00" + b"\0" * 10, "it_len"), (b"\x00\x00\x04\x00\x00\x00\x00\x00", "it_len"),
    (b"\x00\x00\x0c\x00\x00\x00\x00\x80\x00\x00\x00\x80" + b"\0" * 30, "presence"),
    (b"\x00\x00\x08\x00\x00\x00\x00\x00" + b"\x88\x00" + b"\0" * 8, "802.11"),
])
def test_malformed_rejected(buf, why):
    with pytest.raises(MalformedFrame, match=why):
        parse_frame(buf)


def test_encoder_roundtrip_per_chain():
    mpdu = bytes.fromhex("88410000") + bytes(range(1, 19)) + b"\x30\x12" + b"\0\0" + b"\xaa\xaa\x03\0\0\0\x08\x00"
    buf = encode_header(5180, -40, ((0, -45), (1, -128), (1, -41)), tsft_us=123)
    f = parse_frame(buf + mpdu)
    assert f.freq_mhz == 5180 and f.signal_dbm == -40 and f.chains == ((0, -45), (1, -41))
    assert f.ta == bytes(range(7, 13)) and f.seq == 0x123 and f.type == 2 and f.subtype == 8


def test_vendor_namespace_is_skipped():
    # ns0: flags + signal, then vendor ns (skip 5 bytes), then a radiotap ns with signal + antenna
    w0 = (1 << 1) | (1 << 5) | (1 << 30) | (1 << 31)
    w1 = (1 << 29) | (1 << 31)  # vendor namespace word: bit 29 -> back to radiotap
    w2 = (1 << 5) | (1 << 11)
    body = bytes([0, 0xD8])  # flags, signal -40
    body += b"\0" * 0  # offset 16+2 = 18, align 2 ok
    body += b"\x00\x11\x22\x01" + struct.pack("<H", 5) + b"VVVVV"
    body += struct.pack("<bB", -50, 1)
    hdr = struct.pack("<BBHIII", 0, 0, 16 + len(body), w0, w1, w2) + body
    mpdu = b"\xd4\x00\x00\x00" + b"\x02" * 6
    f = parse_frame(hdr + mpdu)
    assert f.signal_dbm == -40 and f.chains == ((1, -50),) and f.ta is None and f.type == 1


def test_scapy_agrees_on_first_namespace(captures):
    scapy_all = pytest.importorskip("scapy.all")
    for r in list(read_frames(captures / "aircrack-ng" / "test1.pcap"))[:50]:
        pkt = scapy_all.RadioTap(r.data)
        f = parse_frame(r.data)
        if hasattr(pkt, "dBm_AntSignal") and pkt.dBm_AntSignal is not None:
            assert pkt.dBm_AntSignal == f.signal_dbm
        if pkt.haslayer(scapy_all.Dot11) and f.ta is not None:
            assert pkt[scapy_all.Dot11].addr2 == mac_str(f.ta)


@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=120))
def test_fuzz_random_bytes(buf):
    try:
        f = parse_frame(buf)
    except MalformedFrame:
        return
    assert f.seq is None or 0 <= f.seq < 4096
    assert all(-128 < dbm < 128 for _a, dbm in f.chains)


@settings(max_examples=1500, deadline=None)
@given(st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=5), st.binary(min_size=0, max_size=80),
       st.integers(0, 200))
def test_fuzz_structured_presence_words(words, tail, it_len_delta):
    words = [w | (1 << 31) for w in words[:-1]] + [words[-1] & ~(1 << 31)]
    raw = b"".join(struct.pack("<I", w) for w in words) + tail
    buf = struct.pack("<BBH", 0, 0, min(4 + len(raw), 8 + it_len_delta)) + raw
    try:
        parse_frame(buf)
    except MalformedFrame:
        pass


@settings(max_examples=1000, deadline=None)
@given(st.sampled_from([105, 119, 163, 113, 1, 127, 0]), st.binary(max_size=160))
def test_fuzz_other_link_types_and_eapol(linktype, buf):
    from wi2sar.runtime.eapol import parse_key

    try:
        f = decode(buf, linktype)
    except MalformedFrame:
        return
    if f.eapol is not None:
        try:
            k = parse_key(f.eapol)
        except MalformedFrame:
            return
        assert 0 <= k.message <= 4 and len(k.mic) == 16


def _vendor_frame():
    w0 = (1 << 1) | (1 << 5) | (1 << 30) | (1 << 31)
    w1 = (1 << 29) | (1 << 31)
    w2 = (1 << 5) | (1 << 11)
    body = bytes([0, 0xD8]) + b"\x00\x11\x22\x01" + struct.pack("<H", 5) + b"VVVVV" + struct.pack("<bB", -50, 1)
    return struct.pack("<BBHIII", 0, 0, 16 + len(body), w0, w1, w2) + body


def test_tshark_reads_our_synthetic_frames_the_same(tmp_path):
    """Cross-check the walker (and the encoder the simulator uses) against tshark on frames tshark has never seen."""
    import shutil
    import subprocess

    from wi2sar.runtime.pcap import write_pcap

    if not shutil.which("tshark"):
        pytest.skip("tshark not installed")
    ta = bytes.fromhex("02aabbccddee")
    mpdu = lambda seq: b"\x88\x09\x00\x00" + bytes(6) + ta + bytes(6) + (seq << 4).to_bytes(2, "little") + b"\0\0"  # noqa: E731
    frames = [encode_header(2412, -40, ((0, -41), (1, -45), (2, -60)), tsft_us=77) + mpdu(1),
              encode_header(5785, -33, ((1, -33),)) + mpdu(4095),
              encode_header(None, None, ((0, -70), (1, -71))) + mpdu(7),
              encode_header(2462, -55, (), flags=0x10) + mpdu(100) + b"\0\0\0\0",
              _vendor_frame() + mpdu(9)]
    path = tmp_path / "synthetic.pcap"
    write_pcap(path, [(1.0 + k, f) for k, f in enumerate(frames)])
    out = subprocess.run(["tshark", "-r", str(path), "-T", "fields", "-E", "separator=|", "-e", "wlan.ta",
                          "-e", "wlan.seq", "-e", "radiotap.channel.freq", "-e", "radiotap.dbm_antsignal",
                          "-e", "radiotap.antenna"], capture_output=True, text=True, timeout=60).stdout
    rows = [line.split("|") for line in out.strip().splitlines()]
    assert len(rows) == len(frames)
    for buf, (t_ta, t_seq, t_freq, t_sig, t_ant) in zip(frames, rows, strict=True):
        f = parse_frame(buf)
        assert f.ta_str == t_ta and str(f.seq) == t_seq and (str(f.freq_mhz) if f.freq_mhz else "") == t_freq
        sigs = [int(x) for x in t_sig.split(",") if x]
        ants = [int(x) for x in t_ant.split(",") if x]
        assert [a for a, _d in f.chains] == ants
        assert [d for _a, d in f.chains] == sigs[-len(ants):] if ants else not f.chains
        assert f.signal_dbm == (sigs[0] if f.signal_dbm is not None else None)
        assert f.retry
