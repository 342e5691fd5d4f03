"""Mission records for offline replay: a pcapng ring of target frames, the per-NIC capture of every frame
(:class:`NicRecorder`, ``OUT/nic/<nic_id>.pcapng``) and an append-only snapshot log."""

from __future__ import annotations

import bisect
import json
import math
import os
import time
from operator import itemgetter
from pathlib import Path

import orjson

from wi2sar.runtime import pcap

CAPTURE_MODE = 0o600  # captures hold the victims' WPA2 handshakes: enough for an offline guess at the passphrase


class PcapngRing:
    """pcapng files ``<prefix>-NNNNN.pcapng`` of at most ``max_bytes`` each, keeping the last ``max_files``.

    One radiotap IDB per interface name (listed up front so every file replays on its own).
    """

    def __init__(self, directory: str | Path, interfaces: list[str], max_bytes: int = 64 << 20,
                 max_files: int = 16, prefix: str = "frames"):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ifaces = list(interfaces)
        self._iid = {n: k for k, n in enumerate(self.ifaces)}
        self.max_bytes, self.max_files, self.prefix = max_bytes, max_files, prefix
        existing = sorted(self.dir.glob(f"{prefix}-*.pcapng"))
        self.n = int(existing[-1].stem.rsplit("-", 1)[1]) if existing else 0
        self.fh = None
        self.size = 0
        self.written = 0
        self._open()

    def _open(self) -> None:
        if self.fh:
            self.fh.close()
        self.n += 1
        self.path = self.dir / f"{self.prefix}-{self.n:05d}.pcapng"
        self.fh = os.fdopen(os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, CAPTURE_MODE), "wb")
        head = pcap.pcapng_shb() + b"".join(pcap.pcapng_idb(n) for n in self.ifaces)
        self.fh.write(head)
        self.size = len(head)
        for old in sorted(self.dir.glob(f"{self.prefix}-*.pcapng"))[:-self.max_files]:
            old.unlink(missing_ok=True)

    def write(self, interface: str, t_s: float, data: bytes) -> None:
        self.write_many(((interface, t_s, data),))

    def write_many(self, frames) -> None:
        """(interface, t_s, bytes) frames in order, their blocks (:func:`wi2sar.runtime.pcap.pcapng_epb`) written at
        once."""
        buf, iid, epb = bytearray(), self._iid, pcap.pcapng_epb
        for interface, t_s, data in frames:
            blk = epb(iid[interface], t_s, data)
            if self.size + len(blk) > self.max_bytes and self.size > 512:
                self.fh.write(buf)
                buf.clear()
                self._open()
            buf += blk
            self.size += len(blk)
            self.written += 1
        if buf:
            self.fh.write(buf)

    def files(self) -> list[Path]:
        return sorted(self.dir.glob(f"{self.prefix}-*.pcapng"))

    def close(self) -> None:
        if self.fh:
            self.fh.close()
            self.fh = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


NIC_EPOCH = ("timestamps are mission seconds since the pcapng epoch: frame.time_epoch = mission time "
             "(0 = takeoff done, the mission loop's clock)")


class NicRecorder:
    """Every frame each NIC delivered, as that NIC's monitor socket would: ``<dir>/<nic_id>.pcapng``.

    Buffered (``flush_bytes`` per file) for a simulated mission; ``flush_each_step`` (a live source: ``for_source``
    sets it from ``source.live``) writes every step's frames at once.

    One file per NIC (radiotap link type; the IDB's ``if_name`` is the NIC's monitor interface name, or its id
    when it has none, ``if_description`` "wi2sar NIC <id>", ``if_MACaddr`` its AP's BSSID) in time order.
    **Epoch**: timestamps are mission seconds (``frame.time_epoch`` = the loop's mission time, 0 at takeoff
    done), nanosecond resolution: ``wi2sar mission --radio pcap --from <dir>`` replays them at the same
    mission times (:class:`wi2sar.mission.sources.PcapSource`).

    ``write(captures, t0_s)`` takes one step's captures ``(nic, t_s, bytes)``; a source may deliver a frame
    time-stamped after the step (the simulated world's later handshake messages) before the next step's
    earlier ones, so frames wait in a small buffer until no later step can deliver anything earlier: everything
    before the current step's start ``t0_s`` is final. A frame older than what was already written is written
    anyway (counted in ``late``); a capture of an unknown NIC opens a file for it. ``close(stations)`` writes
    the rest, and a simulated world's truth (``truth.jsonl``, for scoring a replay; never read by decisions).
    """

    def __init__(self, directory: str | Path, nic_ids, *, interfaces: dict[str, str] | None = None,
                 bssids: dict[str, bytes] | None = None, flush_bytes: int = 1 << 20, flush_each_step: bool = False):
        from wi2sar.runtime.pcap import PcapngWriter

        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._interfaces, self._bssids, self._flush = dict(interfaces or {}), dict(bssids or {}), flush_bytes
        self._new = PcapngWriter
        self.writers: dict = {}
        for nic in nic_ids:
            self._open(nic)
        self._pending: list = []
        self._final = float("-inf")  # everything before this is written
        self.late = 0
        self.flush_each_step = flush_each_step

    @classmethod
    def for_source(cls, directory: str | Path, source) -> NicRecorder:
        """A recorder for a radio source (``RadioWorld``, ``LiveSource``, ``PcapSource``): its NICs, their
        interface names (``source.interfaces`` when it has them) and BSSIDs."""
        return cls(directory, list(source.nic_ids), interfaces=getattr(source, "interfaces", None),
                   bssids=dict(getattr(source, "bssids", {}) or {}),
                   flush_each_step=bool(getattr(source, "live", False)))

    def _open(self, nic: str):
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(nic)) or "nic"
        w = self.writers[nic] = self._new(self.dir / f"{safe}.pcapng", self._interfaces.get(nic) or str(nic),
                                          description=f"wi2sar NIC {nic}", mac=self._bssids.get(nic),
                                          comment=f"wi2sar per-NIC capture of NIC {nic}; {NIC_EPOCH}",
                                          flush_bytes=self._flush, mode=CAPTURE_MODE)
        w.flush()  # a valid (empty) capture even if the mission stops before its first frame
        return w

    @property
    def frames(self) -> int:
        return sum(w.frames for w in self.writers.values())

    def write(self, captures, t0_s: float | None = None) -> None:
        """Record one step's captures; ``t0_s``: the step's start (default: its earliest capture)."""
        if captures:
            self._pending += captures
            if t0_s is None:
                t0_s = min(c[1] for c in captures)
        if t0_s is None or not self._pending:
            return
        self._drain(t0_s)

    def _drain(self, until_s: float) -> None:
        p = self._pending
        p.sort(key=_T)
        k = bisect.bisect_left(p, until_s, key=_T)
        if not k:
            return
        final = self._final
        self.late += bisect.bisect_left(p, final, 0, k, key=_T)
        groups: dict = {}
        for nic, t_s, data in p[:k]:
            g = groups.get(nic)
            if g is None:
                g = groups[nic] = []
            g.append((t_s, data))
        for nic, g in groups.items():
            (self.writers.get(nic) or self._open(nic)).write_many(g)
        self._final = max(final, p[k - 1][1])
        del p[:k]
        if self.flush_each_step:  # a real flight: on disk every step (a crash loses at most one step)
            for w in self.writers.values():
                w.flush()

    def close(self, stations=()) -> None:
        """Write what is buffered, close every file and, for a simulated world, its truth (``truth.jsonl``)."""
        self._drain(float("inf"))
        for w in self.writers.values():
            w.close()
        rows = [{"name": st.name, "victim": bool(st.victim), "mac": st.mac.hex(":"),
                 "pos_ned": [float(x) for x in st.pos_ned], "canopy_m": float(getattr(st, "canopy_m", 0.0)),
                 "events": [[float(a), b] for a, b in getattr(st, "events", ())]} for st in stations]
        if rows:
            with open(self.dir / "truth.jsonl", "wb") as fh:
                fh.write(b"".join(json_line(r) for r in rows))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_T = itemgetter(1)


def jsonable(v):
    """v with NaN/inf floats as None, bytes as text, tuples as lists, keys as str, numpy as Python (for JSON)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (bytes, bytearray)):
        return v.decode(errors="replace").rstrip("\x00")
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if hasattr(v, "tolist"):
        return jsonable(v.tolist())
    return v


def json_line(record: dict) -> bytes:
    """One strict-JSON line (orjson, numpy values included; NaN and infinities written as null), bytes
    decoded as text and non-string keys stringified on the slow path."""
    try:
        return orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_APPEND_NEWLINE)
    except TypeError:
        return orjson.dumps(jsonable(record), default=str, option=orjson.OPT_APPEND_NEWLINE)


class LineWriter:
    """Append-only lines on an O_APPEND descriptor (existing lines are never rewritten).

    ``flush_s`` = 0 writes every line at once (one syscall per line: a live flight loses nothing to a crash);
    > 0 gathers lines and writes them when ``flush_s`` seconds of wall time have passed since the last write,
    and on :meth:`flush`/:meth:`close` (a simulated mission at 100x real time writes thousands of lines per
    second)."""

    def __init__(self, path: str | Path, flush_s: float = 0.0, mode: int = 0o644):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, mode)
        self.flush_s = float(flush_s)
        self._buf: list[bytes] = []
        self._last = time.monotonic()

    def write(self, line: bytes) -> None:
        if self.flush_s <= 0.0:
            os.write(self.fd, line)
            return
        self._buf.append(line)
        now = time.monotonic()
        if now - self._last >= self.flush_s:
            self.flush(now)

    def flush(self, now: float | None = None) -> None:
        if self._buf and self.fd >= 0:
            os.write(self.fd, b"".join(self._buf))
            self._buf.clear()
        self._last = time.monotonic() if now is None else now

    def close(self) -> None:
        if self.fd >= 0:
            self.flush()
            os.close(self.fd)
            self.fd = -1


class SnapshotLog:
    """Append-only JSON lines (O_APPEND: existing lines are never rewritten); ``flush_s``: see
    :class:`LineWriter`."""

    def __init__(self, path: str | Path, flush_s: float = 0.0):
        self.path = Path(path)
        self._w = LineWriter(self.path, flush_s)

    def append(self, snapshot_or_dict) -> None:
        d = snapshot_or_dict.to_json() if hasattr(snapshot_or_dict, "to_json") else snapshot_or_dict
        self._w.write(json_line(d))

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._w.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_log(path: str | Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
