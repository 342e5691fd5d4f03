"""Link-type dispatch: captured record bytes -> :class:`Frame` (radiotap, bare 802.11, Prism, AVS, SLL, Ethernet).

Wired link types (SLL, Ethernet) only carry EAPOL for the handshake verifier: ta = source, ra = destination.
"""

from __future__ import annotations

import struct

from wi2sar.runtime import pcap
from wi2sar.runtime.frame import Frame, MalformedFrame
from wi2sar.runtime.ieee80211 import parse_mpdu
from wi2sar.runtime.radiotap import parse_frame

_ETH_EAPOL = 0x888E


def decode(data: bytes, linktype: int) -> Frame:
    """Parse one record of the given link type. Raises :class:`MalformedFrame` only."""
    if linktype == pcap.LINKTYPE_RADIOTAP:
        return parse_frame(data)
    try:
        if linktype == pcap.LINKTYPE_IEEE802_11:
            return parse_mpdu(data, 0, len(data))
        if linktype in (pcap.LINKTYPE_PRISM, pcap.LINKTYPE_AVS):
            name, fmt = ("prism", "<I") if linktype == pcap.LINKTYPE_PRISM else ("AVS", ">I")
            if len(data) < 8:
                raise MalformedFrame(f"{name} header truncated")
            hl = struct.unpack_from(fmt, data, 4)[0]
            if hl > len(data) or hl < 8:
                raise MalformedFrame(f"{name} header length {hl} out of range")
            return parse_mpdu(data, hl, len(data))
        if linktype == pcap.LINKTYPE_LINUX_SLL:
            if len(data) < 16:
                raise MalformedFrame("SLL header truncated")
            halen = struct.unpack_from(">H", data, 4)[0]
            proto = struct.unpack_from(">H", data, 14)[0]
            src = data[6:12] if halen == 6 else None
            return Frame(src, None, None, False, 2, 0, None, None, (),
                         data[16:] if proto == _ETH_EAPOL else None)
        if linktype == pcap.LINKTYPE_ETHERNET:
            if len(data) < 14:
                raise MalformedFrame("Ethernet header truncated")
            proto = struct.unpack_from(">H", data, 12)[0]
            return Frame(data[6:12], data[0:6], None, False, 2, 0, None, None, (),
                         data[14:] if proto == _ETH_EAPOL else None)
    except MalformedFrame:
        raise
    except (struct.error, IndexError, ValueError) as exc:
        raise MalformedFrame(str(exc)) from None
    raise MalformedFrame(f"unsupported link type {linktype}")
