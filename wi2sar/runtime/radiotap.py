"""Radiotap walker: every namespace (per-chain dBm + antenna index), then the 802.11 header.

Hand-written because no PyPI library parses multi-chain radiotap correctly (scapy/dpkt/pypacker/itamae
measured wrong against tshark on 1,893 real frames; ../shared/notes/wifi.md). Walker rules: alignment
relative to the header start; bit 31 = another presence word; bit 29 = the next word starts a new
radiotap namespace; bit 30 = a vendor namespace (align 2, OUI(3) + sub-ns(1) + skip_length(u16), skipped);
a continuation word without 29/30 carries bits 32+ of the same namespace; an unknown field bit stops
field parsing (what was read is kept). The field layout is compiled once per distinct presence-word bytes
into one ``struct.Struct`` that unpacks every needed field in a single call.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from wi2sar.runtime.frame import Frame, MalformedFrame
from wi2sar.runtime.ieee80211 import SNAP_EAPOL, parse_mpdu

__all__ = ["Frame", "MalformedFrame", "parse_frame", "parse_header", "encode_header", "RadioInfo"]

# bit -> (align, size) for radiotap-namespace fields 0..27 (28 = TLVs: variable, treated as unknown)
FIELDS: dict[int, tuple[int, int]] = {
    0: (8, 8), 1: (1, 1), 2: (1, 1), 3: (2, 4), 4: (1, 2), 5: (1, 1), 6: (1, 1), 7: (2, 2), 8: (2, 2),
    9: (2, 2), 10: (1, 1), 11: (1, 1), 12: (1, 1), 13: (1, 1), 14: (2, 2), 15: (2, 2), 16: (1, 1),
    17: (1, 1), 18: (4, 8), 19: (1, 3), 20: (4, 8), 21: (2, 12), 22: (8, 12), 23: (2, 12), 24: (2, 12),
    25: (2, 6), 26: (1, 1), 27: (2, 4),
}
_FLAGS, _CHANNEL, _SIGNAL, _ANTENNA = 1, 3, 5, 11
_WANT = {_FLAGS: "B", _CHANNEL: "H", _SIGNAL: "b", _ANTENNA: "B"}
F_FCS, F_BADFCS = 0x10, 0x40
_HDR = struct.Struct("<BxHI")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")


class RadioInfo(NamedTuple):
    """Radio metadata of one radiotap header (see :class:`Frame` for meanings)."""

    it_len: int
    flags: int
    freq_mhz: int | None
    signal_dbm: int | None
    chains: tuple[tuple[int, int], ...]
    present_words: tuple[int, ...]


class _Plan(NamedTuple):
    st: struct.Struct  # unpacks the wanted fields, in offset order
    full: struct.Struct  # the same, then fc0, fc1, addr1, addr2, addr3, seq-ctl of a 24-byte 802.11 header
    flags_i: int
    freq_i: int
    sig0_i: int
    pairs: tuple[tuple[int, int], ...]  # (antenna value index, signal value index) per namespace with both
    words: tuple[int, ...]


_CACHE: dict[bytes, _Plan] = {}
_CACHE_MAX = 4096
# the ends of the cached keys (it_len and presence words: 2 + 4 k bytes): a key that equals a frame's bytes up to one
# of them is that frame's whole presence chain (its last word has no extension bit), so a multi-namespace frame
# finds its plan without walking its words first
_KEY_ENDS: list[int] = []


def _presence_end(buf: bytes, it_len: int) -> int:
    """Offset just after the last presence word."""
    off = 4
    while True:
        if off + 4 > it_len:
            raise MalformedFrame("radiotap presence words run past it_len")
        if not buf[off + 3] & 0x80:
            return off + 4
        off += 4


def _compile(buf: bytes, it_len: int, pend: int) -> tuple[_Plan, bool]:
    """Walk the presence words once; returns the plan and whether it may be cached (no vendor skip)."""
    words = tuple(_U32.unpack_from(buf, o)[0] for o in range(4, pend, 4))
    off = pend
    wanted: list[tuple[int, str, int, int]] = []  # (offset, fmt, bit, ns index)
    ns_rt, ext, nsi, stop, cacheable = True, 0, 0, False, True
    for w in words:
        if ns_rt and not stop:
            for bit in range(29):
                if not w >> bit & 1:
                    continue
                b = bit + 32 * ext
                spec = FIELDS.get(b)
                if spec is None:
                    stop = True
                    break
                align, size = spec
                off = (off + align - 1) & -align
                if off + size > it_len:
                    stop = True
                    break
                if b in _WANT:
                    wanted.append((off, _WANT[b], b, nsi))
                off += size
        if w & (1 << 29):
            ns_rt, ext, nsi = True, 0, nsi + 1
        elif w & (1 << 30):
            ns_rt, ext = False, 0
            if not stop:
                off = (off + 1) & -2
                if off + 6 > it_len:
                    stop = True
                else:
                    off += 6 + _U16.unpack_from(buf, off + 4)[0]
                    cacheable = False
        else:
            ext += 1
    fmt, pos = ["<"], 0
    flags_i = freq_i = sig0_i = -1
    per_ns: dict[int, dict[int, int]] = {}
    for k, (o, f, b, n) in enumerate(wanted):
        if o > pos:
            fmt.append(f"{o - pos}x")
        fmt.append(f)
        pos = o + struct.calcsize("<" + f)
        if b == _FLAGS and flags_i < 0:
            flags_i = k
        elif b == _CHANNEL and freq_i < 0:
            freq_i = k
        elif b in (_SIGNAL, _ANTENNA):
            per_ns.setdefault(n, {}).setdefault(b, k)
            if b == _SIGNAL and n == 0 and sig0_i < 0:
                sig0_i = k
    pairs = tuple((d[_ANTENNA], d[_SIGNAL]) for _n, d in sorted(per_ns.items()) if _ANTENNA in d and _SIGNAL in d)
    full = "".join(fmt) + (f"{it_len - pos}x" if it_len > pos else "") + "BB2x6s6s6sH"
    return _Plan(struct.Struct("".join(fmt)), struct.Struct(full), flags_i, freq_i, sig0_i, pairs, words), cacheable


def _plan(buf: bytes, it_len: int) -> _Plan:
    if not buf[7] & 0x80:
        key = buf[2:8]
        pend = 8
    else:
        pend = _presence_end(buf, it_len)
        key = buf[2:pend]
    p = _CACHE.get(key)
    if p is None:
        p, ok = _compile(buf, it_len, pend)
        if ok and len(_CACHE) < _CACHE_MAX:
            _CACHE[bytes(key)] = p
            if pend not in _KEY_ENDS:
                _KEY_ENDS.append(pend)
    return p


def _check(buf: bytes) -> int:
    if len(buf) < 8:
        raise MalformedFrame(f"radiotap header truncated ({len(buf)} bytes)")
    version, it_len, _w0 = _HDR.unpack_from(buf, 0)
    if version != 0:
        raise MalformedFrame(f"radiotap version {version} (expected 0)")
    if it_len < 8 or it_len > len(buf):
        raise MalformedFrame(f"radiotap it_len {it_len} outside [8, {len(buf)}]")
    return it_len


def parse_header(buf: bytes) -> RadioInfo:
    """Radio metadata of the radiotap header at the start of ``buf``."""
    it_len = _check(buf)
    p = _plan(buf, it_len)
    v = p.st.unpack_from(buf, 0)
    chains = tuple((v[a], v[s]) for a, s in p.pairs if v[s] != -128)
    return RadioInfo(it_len, v[p.flags_i] if p.flags_i >= 0 else 0, v[p.freq_i] if p.freq_i >= 0 else None,
                     v[p.sig0_i] if p.sig0_i >= 0 and v[p.sig0_i] != -128 else None, chains, p.words)


def parse_frame(buf: bytes) -> Frame:
    """Radiotap + 802.11 bytes (link type 127, as from a monitor interface) -> :class:`Frame`.

    Raises :class:`MalformedFrame` and nothing else for any input bytes. Fast path: one ``unpack_from``
    for the radiotap fields and the 24-byte management/data header together.
    """
    n = len(buf)
    if n < 8:
        raise MalformedFrame(f"radiotap header truncated ({n} bytes)")
    if buf[0]:
        raise MalformedFrame(f"radiotap version {buf[0]} (expected 0)")
    it_len = buf[2] | buf[3] << 8
    if it_len < 8 or it_len > n:
        raise MalformedFrame(f"radiotap it_len {it_len} outside [8, {n}]")
    if buf[7] & 0x80:
        for e in _KEY_ENDS:
            p = _CACHE.get(buf[2:e])
            if p is not None:
                break
        else:
            p = _plan(buf, it_len)
    else:
        p = _CACHE.get(buf[2:8])
        if p is None:
            p = _plan(buf, it_len)
    if n >= it_len + 24:
        v = p.full.unpack_from(buf)
        fi = p.flags_i
        flags = v[fi] if fi >= 0 else 0
        fc0 = v[-6]
        end = n - 4 if flags & F_FCS else n
        if not fc0 & 4 and end >= it_len + 24:  # management or data: the fused fast path
            fc1 = v[-5]
            qi, si, pr = p.freq_i, p.sig0_i, p.pairs
            s0 = v[si] if si >= 0 else None
            if not pr:
                chains = ()
            elif len(pr) == 1:
                a, s = pr[0]
                chains = ((v[a], v[s]),) if v[s] != -128 else ()
            else:
                chains = tuple([(v[a], v[s]) for a, s in pr if v[s] != -128])
            eapol = None
            if fc0 & 0x08 and not fc1 & 0x40 and not fc0 & 0x40:  # unprotected data with a body
                h = it_len + 24 + (6 if fc1 & 3 == 3 else 0)
                if fc0 & 0x80:
                    h += 6 if fc1 & 0x80 else 2
                if buf[h:h + 8] == SNAP_EAPOL:
                    eapol = bytes(buf[h + 8:end])
            return Frame(v[-3], v[-4], v[-1] >> 4, bool(fc1 & 0x08), (fc0 >> 2) & 3, fc0 >> 4,
                         v[qi] if qi >= 0 else None, None if s0 == -128 else s0, chains, eapol,
                         bool(flags & F_BADFCS), bool(fc1 & 0x40), v[-2])
    v = p.st.unpack_from(buf, 0)
    flags = v[p.flags_i] if p.flags_i >= 0 else 0
    end = n - 4 if flags & F_FCS else n
    s0 = v[p.sig0_i] if p.sig0_i >= 0 else None
    return parse_mpdu(buf, it_len, end, v[p.freq_i] if p.freq_i >= 0 else None, None if s0 == -128 else s0,
                      tuple([(v[a], v[s]) for a, s in p.pairs if v[s] != -128]), bool(flags & F_BADFCS))


def encode_header(freq_mhz: int | None = None, signal_dbm: int | None = None,
                  chains: tuple[tuple[int, int], ...] = (), flags: int = 0, tsft_us: int | None = None) -> bytes:
    """Build an iwlwifi-style radiotap header: namespace 0 (TSFT?, flags, channel, combined signal), then one
    namespace per chain (dBm signal + antenna index). Used by tests, the simulator and the benchmark."""
    words, data = [], bytearray()

    def put(align: int, raw: bytes) -> None:
        while (4 + 4 * n_words + len(data)) % align:
            data.append(0)
        data.extend(raw)

    w0 = 0
    if tsft_us is not None:
        w0 |= 1 << 0
    w0 |= 1 << 1
    if freq_mhz is not None:
        w0 |= 1 << 3
    if signal_dbm is not None:
        w0 |= 1 << 5
    if chains:
        w0 |= (1 << 29) | (1 << 31)
    words.append(w0)
    for k in range(len(chains)):
        w = (1 << 5) | (1 << 11)
        if k < len(chains) - 1:
            w |= (1 << 29) | (1 << 31)
        words.append(w)
    n_words = len(words)
    if tsft_us is not None:
        put(8, struct.pack("<Q", tsft_us))
    put(1, bytes([flags & 0xFF]))
    if freq_mhz is not None:
        put(2, struct.pack("<HH", freq_mhz, 0x00A0 if freq_mhz < 3000 else 0x0140))
    if signal_dbm is not None:
        put(1, struct.pack("<b", signal_dbm))
    for ant, dbm in chains:
        put(1, struct.pack("<bB", dbm, ant))
    it_len = 4 + 4 * n_words + len(data)
    return struct.pack("<BBH", 0, 0, it_len) + b"".join(struct.pack("<I", w) for w in words) + bytes(data)
