"""802.11 MAC header: frame type, addresses, 12-bit sequence number, retry flag, and EAPOL extraction."""

from __future__ import annotations

import struct

from wi2sar.runtime.frame import Frame, MalformedFrame

SNAP_EAPOL = b"\xaa\xaa\x03\x00\x00\x00\x88\x8e"
_U16 = struct.Struct("<H")
_NO_TA_CONTROL = frozenset((12, 13))  # CTS, ACK: receiver address only


def parse_mpdu(buf: bytes, o: int = 0, end: int | None = None, freq_mhz: int | None = None,
               signal_dbm: int | None = None, chains: tuple = (), bad_fcs: bool = False) -> Frame:
    """Parse the 802.11 frame in ``buf[o:end]`` (FCS already excluded from ``end``) into a :class:`Frame`."""
    if end is None:
        end = len(buf)
    n = end - o
    if n < 10:
        raise MalformedFrame(f"802.11 header truncated ({n} bytes)")
    fc0 = buf[o]
    fc1 = buf[o + 1]
    ftype = (fc0 >> 2) & 3
    sub = fc0 >> 4
    retry = bool(fc1 & 0x08)
    protected = bool(fc1 & 0x40)
    if ftype == 1 or ftype == 3:  # control / extension: no sequence number
        ra = buf[o + 4:o + 10]
        if ftype == 3 or sub in _NO_TA_CONTROL:
            ta = None
        elif n >= 16:
            ta = buf[o + 10:o + 16]
        else:
            raise MalformedFrame(f"control frame subtype {sub} truncated ({n} bytes)")
        return Frame(ta, ra, None, retry, ftype, sub, freq_mhz, signal_dbm, chains, None, bad_fcs, protected, None)
    if n < 24:
        raise MalformedFrame(f"802.11 header truncated ({n} bytes)")
    ra = buf[o + 4:o + 10]
    ta = buf[o + 10:o + 16]
    a3 = buf[o + 16:o + 22]
    seq = _U16.unpack_from(buf, o + 22)[0] >> 4
    eapol = None
    if ftype == 2 and not protected and not (sub & 4):
        h = o + 24
        if fc1 & 3 == 3:
            h += 6
        if sub & 8:
            h += 2
            if fc1 & 0x80:
                h += 4
        if buf[h:h + 8] == SNAP_EAPOL:
            eapol = bytes(buf[h + 8:end])
    return Frame(ta, ra, seq, retry, ftype, sub, freq_mhz, signal_dbm, chains, eapol, bad_fcs, protected, a3)


def parse_80211(buf: bytes) -> Frame:
    """A bare 802.11 frame (link type 105, no radio metadata, no FCS)."""
    return parse_mpdu(buf, 0, len(buf))
