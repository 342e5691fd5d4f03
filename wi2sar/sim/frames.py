"""The bytes the drone's monitor interfaces capture: radiotap (per-chain namespaces, as iwlwifi emits them)
+ 802.11 MAC frames (probe request, authentication, association, EAPOL-Key, QoS/null data) + FCS.

Hand-written with ``struct`` because these are *generators* of test bytes (scapy builds radiotap with a
single namespace only); the runtime's parser and scapy check them in the tests.

Radiotap layout (notes/wifi.md): word 0 = TSFT, Flags (FCS at end), Channel, dBm antenna signal (combined,
max over chains), bit 29 + 31; then one radiotap namespace per chain with dBm antenna signal (bit 5) and
antenna index (bit 11). A chain with no energy reads -128 dBm.
"""

from __future__ import annotations

import struct
import zlib

# 802.11 frame types (type, subtype)
MGMT, DATA = 0, 2
ASSOC_REQ, PROBE_REQ, BEACON, AUTH = 0, 4, 8, 11
DATA_PLAIN, NULL, QOS_DATA, QOS_NULL = 0, 4, 8, 12
BROADCAST = b"\xff" * 6
LLC_EAPOL = b"\xaa\xaa\x03\x00\x00\x00\x88\x8e"
LLC_IPV4 = b"\xaa\xaa\x03\x00\x00\x00\x08\x00"

# Key Information bits (big-endian u16)
KI_VER2, KI_PAIRWISE, KI_INSTALL, KI_ACK, KI_MIC, KI_SECURE, KI_ENC = 2, 0x08, 0x40, 0x80, 0x100, 0x200, 0x1000


def mac_bytes(mac: str) -> bytes:
    return bytes.fromhex(mac.replace(":", ""))


def mac_str(b: bytes) -> str:
    return ":".join(f"{x:02x}" for x in b)


def _radiotap_plan(n: int) -> tuple[bytes, struct.Struct]:
    """Fixed bytes (version, length, presence words) and the field Struct of a header with ``n`` chains."""
    words = [(1 << 0) | (1 << 1) | (1 << 3) | ((1 << 5) | (1 << 29) | (1 << 31) if n else 0)]
    words += [(1 << 5) | (1 << 11) | ((1 << 29) | (1 << 31) if k < n - 1 else 0) for k in range(n)]
    off = 4 + 4 * len(words)
    fmt = "<" + "x" * ((-off) % 8)
    off += (-off) % 8 + 8 + 1  # TSFT (align 8), Flags
    fmt += "QB" + "x" * (off % 2) + "HH"
    off += off % 2 + 4
    if n:
        fmt += "b" + "bB" * n
    st = struct.Struct(fmt)
    total = 4 + 4 * len(words) + st.size
    return struct.pack("<BBH", 0, 0, total) + b"".join(struct.pack("<I", w) for w in words), st


_PLANS: dict[int, tuple[bytes, struct.Struct]] = {}


def radiotap(tsft_us: int, freq_mhz: int, chains_dbm: list[int], fcs: bool = True) -> bytes:
    """Radiotap header with a combined signal and one namespace per chain (antenna index = chain order).

    ``chains_dbm``: per-chain dBm (int, -128 = no energy); an empty list gives the AP's own echo (no signal).
    Alignment is relative to the header start (TSFT 8, Channel 2); the layout is compiled once per chain count.
    """
    n = len(chains_dbm)
    plan = _PLANS.get(n)
    if plan is None:
        plan = _PLANS[n] = _radiotap_plan(n)
    head, st = plan
    chan_flags = (0x0100 | 0x0040) if freq_mhz > 4000 else (0x0080 | 0x0040)
    tsft, flags = int(tsft_us) & 0xFFFFFFFFFFFFFFFF, 0x10 if fcs else 0x00
    if not n:
        return head + st.pack(tsft, flags, int(freq_mhz), chan_flags)
    if n == 2:  # the common case (iwlwifi: two chains per NIC), without the generic argument list
        a, b = int(chains_dbm[0]), int(chains_dbm[1])
        return head + st.pack(tsft, flags, int(freq_mhz), chan_flags, max(a, b), a, 0, b, 1)
    valid = [c for c in chains_dbm if c > -128]
    vals = [tsft, flags, int(freq_mhz), chan_flags, max(valid) if valid else -128]
    for k, c in enumerate(chains_dbm):
        vals += [int(c), k]
    return head + st.pack(*vals)


_HDR = struct.Struct("<BBH6s6s6sH")
_QOS = (struct.pack("<H", 0x0006), struct.pack("<H", 0x0000))  # QoS control: data (TID 6), null
_FCS = struct.Struct("<I")


def radiotap_prefix(n: int) -> tuple[bytes, struct.Struct]:
    """The header of ``n`` chains up to its signal fields: fixed bytes and the Struct of (tsft, flags, freq,
    channel flags). ``head + st.pack(...) + signal_tails(chains)[k]`` is :func:`radiotap` byte for byte."""
    head, full = _PLANS.get(n) or _PLANS.setdefault(n, _radiotap_plan(n))
    return head, struct.Struct(full.format[:len(full.format) - (1 + 2 * n if n else 0)])


def channel_flags(freq_mhz: int) -> int:
    """Radiotap channel flags: 5 GHz or 2.4 GHz, OFDM."""
    return (0x0100 | 0x0040) if freq_mhz > 4000 else (0x0080 | 0x0040)


def signal_tails(chains_dbm):
    """Radiotap signal fields of many headers at once: chains (..., n) int dBm (-128 = no energy) -> (..., 1 + 2n)
    int8 (combined = max over chains, then per chain its dBm and antenna index), as :func:`radiotap` packs them."""
    import numpy as np

    c = np.asarray(chains_dbm, int)
    n = c.shape[-1]
    out = np.empty(c.shape[:-1] + (1 + 2 * n,), np.int8)
    out[..., 0] = c.max(axis=-1)
    out[..., 1::2] = c
    out[..., 2::2] = np.arange(n)
    return out


def dot11(ftype: int, subtype: int, addr1: bytes, addr2: bytes, addr3: bytes, seq: int, body: bytes = b"",
          to_ds: bool = False, retry: bool = False, pwr_mgt: bool = False, fcs: bool = True,
          from_ds: bool = False) -> bytes:
    """An 802.11 MAC frame (3-address header, QoS control for QoS subtypes) + body + FCS."""
    fc0 = (subtype << 4) | (ftype << 2)
    fc1 = (0x01 if to_ds else 0) | (0x02 if from_ds else 0) | (0x08 if retry else 0) | (0x10 if pwr_mgt else 0)
    frame = _HDR.pack(fc0, fc1, 0x002C if ftype == DATA else 0x013A, addr1, addr2, addr3, (seq & 0xFFF) << 4)
    if ftype == DATA and subtype & 0x8:
        frame += _QOS[subtype == QOS_NULL]
    frame += body
    if fcs:
        frame += _FCS.pack(zlib.crc32(frame) & 0xFFFFFFFF)
    return frame


def _ie(eid: int, data: bytes) -> bytes:
    return bytes([eid, len(data)]) + data


RSN_IE = _ie(48, b"\x01\x00" + b"\x00\x0f\xac\x04" + b"\x01\x00\x00\x0f\xac\x04" + b"\x01\x00\x00\x0f\xac\x02"
             + b"\x00\x00")
RATES_IE = _ie(1, bytes([0x8C, 0x12, 0x98, 0x24, 0xB0, 0x48, 0x60, 0x6C]))


def beacon(bssid: bytes, ssid: str, seq: int, channel: int = 149) -> bytes:
    """The AP's beacon (100 TU): timestamp, interval, capabilities (privacy), SSID, rates, DS channel, RSN."""
    body = _BEACON_BODIES.get((ssid, channel))
    if body is None:
        body = _BEACON_BODIES[(ssid, channel)] = struct.pack("<QHH", 0, 100, 0x0411) + _ie(0, ssid.encode()) \
            + RATES_IE + _ie(3, bytes([channel])) + RSN_IE
    return dot11(MGMT, BEACON, BROADCAST, bssid, bssid, seq, body)


_BEACON_BODIES: dict[tuple[str, int], bytes] = {}


def probe_request(sa: bytes, ssid: str, seq: int) -> bytes:
    return dot11(MGMT, PROBE_REQ, BROADCAST, sa, BROADCAST, seq, _ie(0, ssid.encode()) + RATES_IE)


def auth_request(sa: bytes, bssid: bytes, seq: int, retry: bool = False) -> bytes:
    return dot11(MGMT, AUTH, bssid, sa, bssid, seq, struct.pack("<HHH", 0, 1, 0), retry=retry)


def assoc_request(sa: bytes, bssid: bytes, ssid: str, seq: int, retry: bool = False) -> bytes:
    body = struct.pack("<HH", 0x0411, 10) + _ie(0, ssid.encode()) + RATES_IE + RSN_IE
    return dot11(MGMT, ASSOC_REQ, bssid, sa, bssid, seq, body, retry=retry)


def data_frame(sa: bytes, bssid: bytes, seq: int, payload: bytes = b"", subtype: int = QOS_DATA,
               retry: bool = False, pwr_mgt: bool = False, from_ap: bool = False) -> bytes:
    """Uplink (to-DS) data frame: addr1 = BSSID, addr2 = station, addr3 = destination (BSSID here)."""
    if from_ap:  # downlink (from-DS): addr1 = station, addr2 = BSSID, addr3 = source
        return dot11(DATA, subtype, sa, bssid, bssid, seq, payload, retry=retry, from_ds=True)
    return dot11(DATA, subtype, bssid, sa, bssid, seq, payload, to_ds=True, retry=retry, pwr_mgt=pwr_mgt)


def eapol_key(key_info: int, replay: int, nonce: bytes, mic: bytes = b"\x00" * 16, key_data: bytes = b"",
              key_length: int = 16) -> bytes:
    """EAPOL-Key frame (802.1X version 2, RSN descriptor) from its version byte to the end of key data."""
    body = struct.pack(">BHHQ", 2, key_info, key_length, replay) + nonce + b"\x00" * 16 + b"\x00" * 8 \
        + b"\x00" * 8 + mic + struct.pack(">H", len(key_data)) + key_data
    return struct.pack(">BBH", 2, 3, len(body)) + body


# -- WPA2-PSK: MICs are produced with the runtime's own key derivation (wi2sar.runtime.wpa) -------------

def with_mic(eapol: bytes, kck_: bytes) -> bytes:
    """EAPOL-Key frame with its MIC field filled (key descriptor version 2: HMAC-SHA1-128)."""
    from wi2sar.runtime import wpa

    return eapol[:81] + wpa.mic(kck_, eapol[:81] + b"\x00" * 16 + eapol[97:], 2) + eapol[97:]


def handshake_frames(passphrase: str, ssid: str, aa: bytes, spa: bytes, anonce: bytes, snonce: bytes,
                     replay: int = 1) -> dict[str, bytes]:
    """The four EAPOL-Key messages of one WPA2-PSK 4-way handshake (M1..M4), MICs valid for ``passphrase``."""
    from wi2sar.runtime import wpa

    k = wpa.kck(wpa.ptk(wpa.pmk(passphrase, ssid), aa, spa, anonce, snonce, 2))
    m1 = eapol_key(KI_VER2 | KI_PAIRWISE | KI_ACK, replay, anonce)
    m2 = with_mic(eapol_key(KI_VER2 | KI_PAIRWISE | KI_MIC, replay, snonce, key_data=RSN_IE, key_length=0), k)
    m3 = with_mic(eapol_key(KI_VER2 | KI_PAIRWISE | KI_INSTALL | KI_ACK | KI_MIC | KI_SECURE | KI_ENC, replay + 1,
                            anonce, key_data=b"\x00" * 56), k)
    m4 = with_mic(eapol_key(KI_VER2 | KI_PAIRWISE | KI_MIC | KI_SECURE, replay + 1, b"\x00" * 32, key_length=0), k)
    return {"M1": m1, "M2": m2, "M3": m3, "M4": m4}


def malformed(rng, kind: int) -> bytes:
    """A damaged capture: 0 bad radiotap version, 1 it_len beyond the frame, 2 truncated 802.11, 3 noise."""
    junk = bytes(rng.integers(0, 256, size=int(rng.integers(4, 60)), dtype="uint8"))
    if kind == 0:
        return b"\x01\x00\x08\x00\x00\x00\x00\x00" + junk
    if kind == 1:
        return b"\x00\x00" + struct.pack("<H", 4000) + b"\x00\x00\x00\x00" + junk
    if kind == 2:
        return radiotap(0, 5745, [-60, -61]) + b"\x88\x01\x2c"
    return junk


def pcap_bytes(records: list[tuple[float, bytes]]) -> bytes:
    """Classic pcap (linktype 127, radiotap) from (t_s, frame) pairs, for logs and tests."""
    out = [struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 127)]
    for t, frame in records:
        sec = int(t)
        out.append(struct.pack("<IIII", sec, int(round((t - sec) * 1e6)) % 1_000_000, len(frame), len(frame)))
        out.append(frame)
    return b"".join(out)
