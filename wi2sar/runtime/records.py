"""Mission records for offline replay: a pcapng ring of target frames and an append-only snapshot log."""

from __future__ import annotations

import json
import os
from pathlib import Path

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


class SnapshotLog:
    """Append-only JSON lines (O_APPEND: existing lines are never rewritten)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def append(self, snapshot_or_dict) -> None:
        d = snapshot_or_dict.to_json() if hasattr(snapshot_or_dict, "to_json") else snapshot_or_dict
        os.write(self.fd, (json.dumps(d, separators=(",", ":")) + "\n").encode())

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_log(path: str | Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
