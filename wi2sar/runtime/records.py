"""Mission records for offline replay: a pcapng ring of target frames and an append-only snapshot log."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import orjson

from wi2sar.runtime import pcap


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
        self.fh = open(self.path, "wb")
        head = pcap.pcapng_shb() + b"".join(pcap.pcapng_idb(n) for n in self.ifaces)
        self.fh.write(head)
        self.size = len(head)
        for old in sorted(self.dir.glob(f"{self.prefix}-*.pcapng"))[:-self.max_files]:
            old.unlink(missing_ok=True)

    def write(self, interface: str, t_s: float, data: bytes) -> None:
        blk = pcap.pcapng_epb(self._iid[interface], t_s, data)
        if self.size + len(blk) > self.max_bytes and self.size > 512:
            self._open()
        self.fh.write(blk)
        self.size += len(blk)
        self.written += 1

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
