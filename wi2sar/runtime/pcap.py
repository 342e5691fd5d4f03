"""pcap and pcapng reading (every record with its link type) and writing.

Hand-written (stdlib struct) because it sits on the 250k frames/s replay path, must keep every pcapng
block's interface name and link type (one interface per NIC), and must survive truncated files.

Timestamps are read as ``ticks / resolution`` (an exact integer division, so a nanosecond pcapng time of
mission seconds reads back to the nearest float), plus the IDB's ``if_tsoffset`` seconds when present.
:class:`PcapngWriter` is the fast per-NIC writer (nanosecond EPBs from preformatted headers, buffered).
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Iterable, Iterator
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
    return iter_bytes(_map_file(path), str(path))


def _map_file(path: str | Path) -> bytes | mmap.mmap:
    """The file's bytes: memory-mapped when large (a 15-minute NIC capture need not sit in memory twice)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size < 1 << 20:
                return fh.read()
            return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except OSError as exc:
        raise UserError(f"{path}: cannot read capture ({exc.strerror})") from None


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
    ifaces: list[tuple[int, int, str, int]] = []  # (linktype, ticks per second, name, if_tsoffset seconds)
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
                lt, div, name, tso = ifaces[iid]
                yield new(Record, (((hi << 32) | lo) / div + tso, data[off + 28:off + 28 + cap], lt, name))
        elif btype == 1:  # IDB
            info = _idb(data, off, blen, hdr.format[0], len(ifaces))
            ifaces.append((info.linktype, info.ticks_per_s, info.name, info.tsoffset_s))
        elif btype == 3 and ifaces:  # SPB
            endian = hdr.format[0]
            orig = struct.unpack_from(endian + "I", data, off + 8)[0]
            cap = min(orig, blen - 16)
            lt, _div, name, _tso = ifaces[0]
            yield Record(0.0, data[off + 12:off + 12 + cap], lt, name)
        elif btype == 2:  # obsolete packet block
            endian = hdr.format[0]
            iid, _drops, hi, lo, cap = struct.unpack_from(endian + "HHIII", data, off + 8)
            if iid < len(ifaces) and 28 + cap <= blen:
                lt, div, name, tso = ifaces[iid]
                yield Record(((hi << 32) | lo) / div + tso, data[off + 28:off + 28 + cap], lt, name)
        off += blen


class Interface(NamedTuple):
    """A pcapng Interface Description Block: link type, ``if_name``, ``if_description``, ``if_MACaddr`` (6 bytes
    or None), timestamp ticks per second (``if_tsresol``) and ``if_tsoffset`` seconds."""

    linktype: int
    name: str
    description: str
    mac: bytes | None
    ticks_per_s: int
    tsoffset_s: int


def _idb(data, off: int, blen: int, endian: str, index: int) -> Interface:
    body = off + 8
    lt = struct.unpack_from(endian + "H", data, body)[0]
    div, name, desc, mac, tso = 1_000_000, str(index), "", None, 0
    for code, val in _options(data, body + 8, off + blen - 4, endian):
        if code == 9 and val:
            r = val[0]
            div = 2 ** (r & 0x7F) if r & 0x80 else 10 ** r
        elif code == 2:
            name = val.rstrip(b"\0").decode("utf-8", "replace")
        elif code == 3:
            desc = val.rstrip(b"\0").decode("utf-8", "replace")
        elif code == 6 and len(val) >= 6:
            mac = bytes(val[:6])
        elif code == 14 and len(val) >= 8:
            tso = struct.unpack_from(endian + "q", val)[0]
    return Interface(lt, name, desc, mac, div, tso)


def interfaces(path: str | Path) -> list[Interface]:
    """The interfaces a pcapng file declares before its first packet (pcap: one unnamed interface "0").

    Raises UserError if the file is missing or is neither pcap nor pcapng."""
    data = _map_file(path)
    magic = data[:4]
    if magic in _PCAP_MAGIC:
        endian, tick = _PCAP_MAGIC[magic]
        lt = struct.unpack_from(endian + "I", data, 20)[0] & 0x0FFFFFFF if len(data) >= 24 else 0
        return [Interface(lt, "0", "", None, round(1 / tick), 0)]
    if magic != _PCAPNG_SHB:
        raise UserError(f"{path}: not a pcap or pcapng file (magic {bytes(magic).hex() or 'empty'})")
    out: list[Interface] = []
    off, n = 0, len(data)
    endian = "<"
    while off + 12 <= n:
        if data[off:off + 4] == _PCAPNG_SHB:
            endian = "<" if data[off + 8:off + 12] == b"\x4d\x3c\x2b\x1a" else ">"
        btype, blen = struct.unpack_from(endian + "II", data, off)
        if blen < 12 or blen % 4 or off + blen > n or btype in (2, 3, 6):
            break
        if btype == 1:
            out.append(_idb(data, off, blen, endian, len(out)))
        off += blen
    return out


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
    """An EPB in microseconds (pcapng's default resolution), packed whole from a format kept per frame length."""
    ts = max(int(round(t_s * 1e6)), 0)  # pcapng times are unsigned: a frame before the epoch is written at it
    n = len(data)
    pack, blen = _EPB_PACK.get(n) or _epb_pack(n)
    return pack(6, blen, iface_id, ts >> 32, ts & 0xFFFFFFFF, n, n, data, blen)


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


_EPB_PACK: dict[int, tuple] = {}  # captured length -> (pack of the whole EPB, block length); bounded
_EPB_PACK_MAX = 8192


def _epb_pack(n: int) -> tuple:
    """One ``pack`` for a whole EPB of an ``n``-byte frame: header, the bytes, padding, length."""
    pad = -n & 3
    st = (struct.Struct(f"<7I{n}s{pad}xI").pack, 32 + n + pad)
    if len(_EPB_PACK) < _EPB_PACK_MAX:
        _EPB_PACK[n] = st
    return st


def pcapng_idb_ns(name: str, linktype: int = LINKTYPE_RADIOTAP, description: str = "",
                  mac: bytes | None = None) -> bytes:
    """An IDB with nanosecond timestamps (``if_tsresol`` 9), ``if_name``, optional ``if_description`` and
    ``if_MACaddr``."""
    opts = _opt(2, name.encode())
    if description:
        opts += _opt(3, description.encode())
    if mac:
        opts += _opt(6, bytes(mac[:6]))
    opts += _opt(9, b"\x09") + b"\0\0\0\0"
    blen = 20 + len(opts)
    return struct.pack("<IIHHI", 1, blen, linktype, 0, 0) + opts + struct.pack("<I", blen)


def pcapng_shb_comment(comment: str) -> bytes:
    """A section header block naming wi2sar (``shb_userappl``) with an ``opt_comment``."""
    opts = _opt(1, comment.encode()) + _opt(4, b"wi2sar") + b"\0\0\0\0"
    blen = 28 + len(opts)
    return struct.pack("<IIIHHq", 0x0A0D0D0A, blen, 0x1A2B3C4D, 1, 0, -1) + opts + struct.pack("<I", blen)


class PcapngWriter:
    """One interface's capture file: SHB, one IDB (nanosecond timestamps), then an EPB per frame.

    Cheap per frame (a 15-minute simulated mission writes every frame of five NICs): one ``pack`` of the whole
    block from a format preformatted per frame length (header, bytes, padding, trailing length), appended to a
    buffer written every ``flush_bytes``.
    Timestamps are ``round(t_s * 1e9)`` ticks, read back by :func:`read_frames` as ``ticks / 1e9``; a negative
    ``t_s`` is written as 0 and counted in ``clamped``. The file is created (truncated) with ``mode``.
    """

    def __init__(self, path: str | Path, name: str, *, linktype: int = LINKTYPE_RADIOTAP, description: str = "",
                 mac: bytes | None = None, comment: str = "", flush_bytes: int = 1 << 20, mode: int = 0o644):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
        self.flush_bytes = int(flush_bytes)
        self.frames = 0
        self.clamped = 0
        self._buf = bytearray(pcapng_shb_comment(comment) if comment else pcapng_shb())
        self._buf += pcapng_idb_ns(name, linktype, description, mac)

    def write(self, t_s: float, data: bytes) -> None:
        """Append one frame captured at ``t_s`` seconds (pcapng epoch)."""
        self.write_many(((t_s, data),))

    def write_many(self, records: Iterable[tuple[float, bytes]]) -> None:
        """Append (t_s, bytes) frames in order."""
        buf, get, k = self._buf, _EPB_PACK.get, 0
        for t_s, data in records:
            n = len(data)
            st = get(n) or _epb_pack(n)
            ts = int(t_s * 1e9 + 0.5)
            if ts < 0:
                ts = 0
                self.clamped += 1
            buf += st[0](6, st[1], 0, ts >> 32, ts & 0xFFFFFFFF, n, n, data, st[1])
            k += 1
        self.frames += k
        if len(buf) >= self.flush_bytes:
            self.flush()

    def flush(self) -> None:
        if self._buf and self.fd >= 0:
            off = 0
            with memoryview(self._buf) as view:  # every view released before the buffer shrinks
                while off < len(view):
                    with view[off:] as part:
                        off += os.write(self.fd, part)
            self._buf.clear()

    def close(self) -> None:
        if self.fd >= 0:
            self.flush()
            os.close(self.fd)
            self.fd = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
