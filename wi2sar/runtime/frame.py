"""The parsed-frame record shared by the whole runtime, its one typed error, and MAC helpers."""

from __future__ import annotations

from typing import NamedTuple


class MalformedFrame(ValueError):
    """A frame that cannot be parsed (truncated, bad radiotap version/length, ...).

    The only exception :func:`wi2sar.runtime.radiotap.parse_frame` raises; capture loops count it and go on.
    """


class Frame(NamedTuple):
    """One received 802.11 frame with its radio metadata.

    ta/ra: 6 raw bytes or None (CTS/ACK carry no TA); seq: 12-bit sequence number or None (control
    frames); type/subtype: 802.11 frame control (``type_subtype`` = type << 4 | subtype, as tshark);
    freq_mhz: radiotap channel or None; signal_dbm: dBm antenna signal of the first radiotap namespace
    (combined) or None; chains: ((antenna index, dBm), ...) from every namespace carrying both, -128 dropped;
    eapol: the 802.1X PDU (bytes from its version octet) for unprotected EAPOL data frames, else None.
    """

    ta: bytes | None
    ra: bytes | None
    seq: int | None
    retry: bool
    type: int
    subtype: int
    freq_mhz: int | None
    signal_dbm: int | None
    chains: tuple[tuple[int, int], ...]
    eapol: bytes | None
    bad_fcs: bool = False
    protected: bool = False
    addr3: bytes | None = None

    @property
    def type_subtype(self) -> int:
        return (self.type << 4) | self.subtype

    @property
    def ta_str(self) -> str | None:
        return mac_str(self.ta)


def mac_str(mac: bytes | None) -> str | None:
    """b'\\x00\\x11...' -> '00:11:...' (lowercase colon hex); None stays None."""
    return None if mac is None else mac.hex(":")


def mac_bytes(text: str) -> bytes:
    """'00:11:22:33:44:55' (or '-' separated / bare hex) -> 6 bytes. Raises ValueError on bad input."""
    h = text.strip().replace(":", "").replace("-", "")
    b = bytes.fromhex(h)
    if len(b) != 6:
        raise ValueError(f"expected a 6-byte MAC address, got {text!r}")
    return b
