"""pcap and pcapng reading (every record with its link type) and writing.

Hand-written (stdlib struct) because it sits on the 250k frames/s replay path, must keep every pcapng
block's interface name and link type (one interface per NIC), and must survive truncated files.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, NamedTuple

from wi2sar.errors import UserError

LINKTYPE_ETHERNET = 1
LINKTYPE_IEEE802_11 = 105
LINKTYPE_LINUX_SLL = 113
LINKTYPE_PRISM = 119
LINKTYPE_RADIOTAP = 127
LINKTYPE_AVS = 163

_PCAP_MAGIC = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6), b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9), b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
_PCAPNG_SHB = b"\x0a\x0d\x0d\x0a"


class Record(NamedTuple):
    """One captured packet: time (s since epoch), bytes, link type, interface (pcapng IDB name or index)."""

    t_s: float
    data: bytes
    linktype: int
    iface: str


def read_frames(path: str | Path) -> Iterator[Record]:
    """Yield every record of a pcap or pcapng file. A truncated tail ends the iteration quietly.

    Raises UserError if the file is missing or is neither pcap nor pcapng.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read capture ({exc.strerror})") from None
    return iter_bytes(data, str(path))


def iter_bytes(data: bytes, name: str = "<bytes>") -> Iterator[Record]:
    magic = data[:4]
    if magic in _PCAP_MAGIC:
        return _pcap(data, *_PCAP_MAGIC[magic])
    if magic == _PCAPNG_SHB:
        return _pcapng(data)
    raise UserError(f"{name}: not a pcap or pcapng file (magic {magic.hex() or 'empty'})")


def _pcap(data: bytes, endian: str, tick: float) -> Iterator[Record]:
    if len(data) < 24:
        return
    linktype = struct.unpack_from(endian + "I", data, 20)[0] & 0x0FFFFFFF
    rec = struct.Struct(endian + "IIII")
    off, n = 24, len(data)
    new = tuple.__new__
    while off + 16 <= n:
        sec, frac, incl, _orig = rec.unpack_from(data, off)
        off += 16
        if off + incl > n:
            return
        yield new(Record, (sec + frac * tick, data[off:off + incl], linktype, "0"))
        off += incl


def _pcapng(data: bytes) -> Iterator[Record]:
    off, n = 0, len(data)
    hdr = struct.Struct("<II")
    epb = struct.Struct("<IIIII")
    ifaces: list[tuple[int, float, str]] = []  # (linktype, tick, name)
    new = tuple.__new__
    while off + 12 <= n:
        if data[off:off + 4] == _PCAPNG_SHB:
            endian = "<" if data[off + 8:off + 12] == b"\x4d\x3c\x2b\x1a" else ">"
            hdr, epb = struct.Struct(endian + "II"), struct.Struct(endian + "IIIII")
            ifaces = []
        btype, blen = hdr.unpack_from(data, off)
        if blen < 12 or blen % 4 or off + blen > n:
            return
        if btype == 6:  # EPB
            _, iid, hi, lo, cap = epb.unpack_from(data, off + 4)
            if iid < len(ifaces) and 28 + cap <= blen:
                lt, tick, name = ifaces[iid]
                yield new(Record, (((hi << 32) | lo) * tick, data[off + 28:off + 28 + cap], lt, name))
        elif btype == 1:  # IDB
            endian = hdr.format[0] if isinstance(hdr.format, str) else "<"
            body = off + 8
            lt = struct.unpack_from(endian + "H", data, body)[0]
            tick, name = 1e-6, str(len(ifaces))
            for code, val in _options(data, body + 8, off + blen - 4, endian):
                if code == 9 and val:
                    r = val[0]
                    tick = 2.0 ** -(r & 0x7F) if r & 0x80 else 10.0 ** -r
                elif code == 2:
                    name = val.rstrip(b"\0").decode("utf-8", "replace")
            ifaces.append((lt, tick, name))
        elif btype == 3 and ifaces:  # SPB
            endian = hdr.format[0]
            orig = struct.unpack_from(endian + "I", data, off + 8)[0]
            cap = min(orig, blen - 16)
            lt, _tick, name = ifaces[0]
            yield Record(0.0, data[off + 12:off + 12 + cap], lt, name)
        elif btype == 2:  # obsolete packet block
            endian = hdr.format[0]
            iid, _drops, hi, lo, cap = struct.unpack_from(endian + "HHIII", data, off + 8)
            if iid < len(ifaces) and 28 + cap <= blen:
                lt, tick, name = ifaces[iid]
                yield Record(((hi << 32) | lo) * tick, data[off + 28:off + 28 + cap], lt, name)
        off += blen


def _options(data: bytes, off: int, end: int, endian: str) -> Iterator[tuple[int, bytes]]:
    while off + 4 <= end:
        code, ln = struct.unpack_from(endian + "HH", data, off)
        if code == 0:
            return
        yield code, data[off + 4:off + 4 + ln]
        off += 4 + ((ln + 3) & ~3)


# ---------------------------------------------------------------- writing


def pcap_header(linktype: int = LINKTYPE_RADIOTAP, snaplen: int = 65535) -> bytes:
    return struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, snaplen, linktype)


def pcap_record(t_s: float, data: bytes) -> bytes:
    sec = int(t_s)
    usec = int(round((t_s - sec) * 1e6))
    if usec >= 1_000_000:
        sec, usec = sec + 1, usec - 1_000_000
    return struct.pack("<IIII", sec, usec, len(data), len(data)) + data


def write_pcap(path: str | Path, records, linktype: int = LINKTYPE_RADIOTAP) -> int:
    """Write (t_s, bytes) pairs as a classic pcap; returns the record count."""
    k = 0
    with open(path, "wb") as fh:
        fh.write(pcap_header(linktype))
        for t_s, data in records:
            fh.write(pcap_record(t_s, data))
            k += 1
    return k


def _opt(code: int, val: bytes) -> bytes:
    return struct.pack("<HH", code, len(val)) + val + b"\0" * (-len(val) % 4)


def pcapng_shb() -> bytes:
    opts = _opt(4, b"wi2sar") + b"\0\0\0\0"
    blen = 28 + len(opts)
    return struct.pack("<IIIHHq", 0x0A0D0D0A, blen, 0x1A2B3C4D, 1, 0, -1) + opts + struct.pack("<I", blen)


def pcapng_idb(name: str, linktype: int = LINKTYPE_RADIOTAP) -> bytes:
    opts = _opt(2, name.encode()) + _opt(9, b"\x06") + b"\0\0\0\0"
    blen = 20 + len(opts)
    return struct.pack("<IIHHI", 1, blen, linktype, 0, 0) + opts + struct.pack("<I", blen)


def pcapng_epb(iface_id: int, t_s: float, data: bytes) -> bytes:
    ts = int(round(t_s * 1e6))
    pad = b"\0" * (-len(data) % 4)
    blen = 32 + len(data) + len(pad)
    return (struct.pack("<IIIIIII", 6, blen, iface_id, ts >> 32, ts & 0xFFFFFFFF, len(data), len(data))
            + data + pad + struct.pack("<I", blen))


def write_pcapng(fh: BinaryIO, ifaces: list[str], records) -> int:
    """Write (iface index, t_s, bytes) triples as pcapng with one radiotap IDB per name; returns the count."""
    fh.write(pcapng_shb())
    for name in ifaces:
        fh.write(pcapng_idb(name))
    k = 0
    for iid, t_s, data in records:
        fh.write(pcapng_epb(iid, t_s, data))
        k += 1
    return k
