"""Append-only JSON-lines log of telemetry and every command (one object per line, written per line on a flight).

Each record: ``{"t_s": <link clock>, "wall_s": <unix time>, "kind": ..., ...fields}``. The file is opened
in append mode and never rewritten; :func:`read_log` reads it back (skipping a torn last line).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from wi2sar.runtime.records import json_line, jsonable


class TelemetryLog:
    """``log.write(kind, t_s, **fields)``; ``None`` path = in-memory only (``records``). ``flush_s``: 0 writes
    each line at once (a real flight), > 0 gathers lines for that many wall seconds
    (:class:`wi2sar.runtime.records.LineWriter`; a simulated mission at 100x real time)."""

    def __init__(self, path: str | Path | None = None, keep: bool = False, flush_s: float = 0.0):
        from wi2sar.runtime.records import LineWriter

        self.path = Path(path) if path is not None else None
        self._w = LineWriter(self.path, flush_s) if self.path is not None else None
        self.keep = keep or self.path is None
        self.records: list[dict] = []

    def write(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        rec = {"t_s": t_s, "wall_s": round(time.time(), 3), "kind": kind, **fields}
        if self._w is not None:
            self._w.write(json_line(rec))
        if self.keep:
            self.records.append(jsonable(rec))

    def flush(self) -> None:
        if self._w is not None:
            self._w.flush()

    def close(self) -> None:
        if self._w is not None:
            self._w.close()
            self._w = None


def read_log(path: str | Path) -> list[dict]:
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
