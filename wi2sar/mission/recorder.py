"""The mission's recorder: the only part that writes files, all of them append-only.

``mission.jsonl`` (events, faults, counters), ``decisions.jsonl`` (every decision's inputs and command;
``wi2sar mission --replay DIR`` re-runs them), ``snapshots.jsonl`` (every estimated snapshot with the pose it was
heard from), ``telemetry.jsonl`` (the autopilot link's log), ``frames-*.pcapng`` (a proven target's frames and the
handshakes, a size-bounded ring) and ``nic/<nic_id>.pcapng`` (everything each NIC delivered, as it delivered it:
``wi2sar mission --radio pcap --from DIR/nic`` feeds it back through the capture path). Secrets never reach a file.
"""

from __future__ import annotations

from pathlib import Path

from wi2sar.errors import UserError


class JsonLog:
    """Append-only JSON lines (O_APPEND); ``flush_s``: see :class:`wi2sar.runtime.records.LineWriter`."""

    def __init__(self, path: Path, flush_s: float = 0.0):
        from wi2sar.runtime.records import SnapshotLog

        self._log = SnapshotLog(path, flush_s)

    def write(self, event: str, t_s: float, /, **kw) -> None:
        self._log.append({"event": event, "t_s": round(float(t_s), 4), **kw})

    def flush(self) -> None:
        self._log.flush()

    def close(self) -> None:
        self._log.close()


class Recorder:
    """Every log of one mission in ``out``. ``flush_s``: lines gathered for this long (a simulated mission at 100x
    real time; 0 = every line at once, as on a real flight); ``ring_max_bytes`` / ``ring_max_files``: the
    target-frame ring's bounds; ``source``: the radio source (its NIC ids and BSSIDs name the per-NIC files; a
    source with ``nic_recorder(directory)`` writes them itself)."""

    def __init__(self, out: str | Path, source, flush_s: float = 0.0, ring_max_bytes: int = 64 << 20,
                 ring_max_files: int = 16):
        from wi2sar.runtime.records import NicRecorder, PcapngRing

        self.out = Path(out)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"--out {self.out}: cannot create ({exc.strerror})") from None
        self.events = JsonLog(self.out / "mission.jsonl", flush_s)
        self.decisions = JsonLog(self.out / "decisions.jsonl", flush_s)
        self.snapshots = JsonLog(self.out / "snapshots.jsonl", flush_s)
        self.telemetry = None
        try:
            from wi2sar.flight.telemetry_log import TelemetryLog

            self.telemetry = TelemetryLog(self.out / "telemetry.jsonl", flush_s=flush_s)
        except OSError as exc:  # the mission flies on without its telemetry log, and says so
            self.events.write("fault", 0.0, what=f"telemetry log not written ({exc})")
        self.ring = PcapngRing(self.out, list(source.nic_ids), max_bytes=ring_max_bytes, max_files=ring_max_files,
                               prefix="frames")
        # the per-NIC files: the source's own where it keeps them (the simulated world in a process of its own
        # records each step's captures there, with the same NicRecorder), else written here
        self.nic = (source.nic_recorder(self.out / "nic") if hasattr(source, "nic_recorder")
                    else NicRecorder.for_source(self.out / "nic", source))

    def event(self, name: str, t_s: float, /, **kw) -> None:
        self.events.write(name, t_s, **kw)

    def decision(self, t_s: float, /, **kw) -> None:
        self.decisions.write("decision", t_s, **kw)

    def snapshot(self, t_s: float, /, **kw) -> None:
        self.snapshots.write("snapshot", t_s, **kw)

    def captures(self, caps, t0_s: float) -> None:
        """Everything the NICs delivered in a tick (per-NIC pcapng)."""
        self.nic.write(caps, t0_s)

    def kept(self, frames) -> None:
        """Target and handshake frames (nic, t_s, bytes) into the ring."""
        if frames:
            self.ring.write_many(frames)

    def flush(self) -> None:
        for lg in (self.events, self.decisions, self.snapshots, self.telemetry):
            if lg is not None:
                lg.flush()

    def close(self, stations=()) -> None:
        """Close the frame files (``stations``: the simulation's truth, for nic/truth.jsonl) and flush the logs."""
        self.ring.close()
        self.nic.close(stations)
        self.flush()

    def close_logs(self) -> None:
        for lg in (self.events, self.decisions, self.snapshots, self.telemetry):
            if lg is not None:
                lg.close()


__all__ = ["Recorder", "JsonLog"]
