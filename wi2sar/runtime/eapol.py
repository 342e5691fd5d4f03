"""EAPOL-Key frames (802.1X type 3): key information, nonces, MIC, key data, message class, PMKID KDE."""

from __future__ import annotations

import struct
from typing import NamedTuple

from wi2sar.runtime.frame import MalformedFrame

EAPOL_KEY = 3
MIC_OFFSET, MIC_LEN = 81, 16
_HDR = struct.Struct(">BBHBHHQ32s16s8s8s16sH")  # 99 bytes up to the key data
KI_VERSION, KI_PAIRWISE, KI_INSTALL, KI_ACK, KI_MIC, KI_SECURE = 0x0007, 0x0008, 0x0040, 0x0080, 0x0100, 0x0200
PMKID_KDE = b"\x00\x0f\xac\x04"


class EapolKey(NamedTuple):
    """One EAPOL-Key PDU. ``raw`` is the PDU truncated to 4 + body length (what the MIC covers)."""

    raw: bytes
    descriptor_type: int  # 2 = RSN (WPA2), 254 = WPA1
    key_info: int
    key_length: int
    replay_counter: int
    nonce: bytes
    mic: bytes
    key_data: bytes

    @property
    def descriptor_version(self) -> int:
        return self.key_info & KI_VERSION

    @property
    def message(self) -> int:
        """4-way handshake message number 1..4 (rules of the notes), 0 for group-key/unknown frames."""
        ki = self.key_info
        if not ki & KI_PAIRWISE:
            return 0
        ack, mic = bool(ki & KI_ACK), bool(ki & KI_MIC)
        if ack and not mic:
            return 1
        if ack and mic and ki & KI_INSTALL:
            return 3
        if not ack and mic:
            return 2 if self.key_data else 4
        return 0

    def mic_zeroed(self) -> bytes:
        """The PDU with its MIC field zeroed: the input of :func:`wi2sar.runtime.wpa.mic`."""
        return self.raw[:MIC_OFFSET] + b"\0" * MIC_LEN + self.raw[MIC_OFFSET + MIC_LEN:]

    def pmkid(self) -> bytes | None:
        """The PMKID KDE of an M1's key data (16 bytes), if present."""
        d, i = self.key_data, 0
        while i + 2 <= len(d):
            t, ln = d[i], d[i + 1]
            if t == 0xDD and ln >= 20 and d[i + 2:i + 6] == PMKID_KDE:
                return bytes(d[i + 6:i + 22])
            i += 2 + ln
        return None


def parse_key(pdu: bytes) -> EapolKey:
    """Parse an 802.1X PDU that must be an EAPOL-Key frame. Raises :class:`MalformedFrame` otherwise."""
    if len(pdu) < 4 or pdu[1] != EAPOL_KEY:
        raise MalformedFrame("not an EAPOL-Key frame")
    body_len = struct.unpack_from(">H", pdu, 2)[0]
    raw = bytes(pdu[:4 + body_len])
    if len(raw) < 4 + body_len or len(raw) < _HDR.size:
        raise MalformedFrame(f"EAPOL-Key truncated ({len(pdu)} bytes, body {body_len})")
    (_v, _t, _l, dtype, ki, klen, rc, nonce, _iv, _rsc, _id, mic, kd_len) = _HDR.unpack_from(raw, 0)
    if dtype not in (2, 254):
        raise MalformedFrame(f"EAPOL-Key descriptor type {dtype} (expected 2 or 254)")
    if _HDR.size + kd_len > len(raw):
        raise MalformedFrame("EAPOL-Key key data length runs past the frame")
    return EapolKey(raw, dtype, ki, klen, rc, nonce, mic, raw[_HDR.size:_HDR.size + kd_len])
