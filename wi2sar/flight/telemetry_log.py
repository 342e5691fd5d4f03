"""Append-only JSON-lines log of telemetry and every command (one object per line, flushed per line).

Each record: ``{"t_s": <link clock>, "wall_s": <unix time>, "kind": ..., ...fields}``. The file is opened
in append mode and never rewritten; :func:`read_log` reads it back (skipping a torn last line).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (bytes, bytearray)):
        return v.decode(errors="replace").rstrip("\x00")
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if hasattr(v, "tolist"):
        return _clean(v.tolist())
    return v


class TelemetryLog:
    """``log.write(kind, t_s, **fields)``; ``None`` path = in-memory only (``records``)."""

    def __init__(self, path: str | Path | None = None, keep: bool = False):
        self.path = Path(path) if path is not None else None
        self._fh = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", buffering=1)
        self.keep = keep or self.path is None
        self.records: list[dict] = []

    def write(self, kind: str, t_s: float | None = None, **fields: Any) -> None:
        rec = {"t_s": t_s, "wall_s": round(time.time(), 3), "kind": kind, **fields}
        if self._fh is not None:
            try:
                line = json.dumps(rec, separators=(",", ":"), allow_nan=False)
            except (TypeError, ValueError):  # numpy values, bytes, NaN: the slow path
                rec = _clean(rec)
                line = json.dumps(rec, separators=(",", ":"), default=str)
            self._fh.write(line + "\n")
        if self.keep:
            self.records.append(_clean(rec))

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_log(path: str | Path) -> list[dict]:
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
