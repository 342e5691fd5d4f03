"""Snapshot aggregation: one RSS vector per MPDU, keyed by (transmitter, sequence number) across NICs.

A key's buffer is emitted when every NIC has reported it ("complete") or when ``timeout_s`` has passed
since it was first heard ("timed out"); antennas that did not report are NaN with ``mask`` False.
Retries of a key a NIC already reported, late copies of an emitted key, the APs' own echoes, frames
without signal and (with ``accept``) strangers are counted and dropped. Memory is bounded: strangers
never allocate state, pending keys are capped at ``max_pending`` and remembered keys at ``max_done``.
"""

from __future__ import annotations

from collections.abc import Callable, Container
from typing import NamedTuple

import numpy as np

from wi2sar.runtime.frame import Frame, mac_str

NAN = float("nan")


class Snapshot(NamedTuple):
    """One MPDU's RSS across the array. rss_dbm, mask: (N,) in layout order; t_s: first heard."""

    ta: bytes
    seq: int
    t_s: float
    rss_dbm: np.ndarray
    mask: np.ndarray
    complete: bool
    n_nics: int
    freq_mhz: int | None

    def to_json(self) -> dict:
        return {"ta": mac_str(self.ta), "seq": self.seq, "t_s": self.t_s,
                "rss_dbm": [None if v != v else float(v) for v in self.rss_dbm.tolist()],
                "complete": self.complete, "n_nics": self.n_nics, "freq_mhz": self.freq_mhz}


COUNTERS = ("frames", "accepted", "no_ta", "no_seq", "bad_fcs", "echo", "no_signal", "stranger",
            "unknown_nic", "retry", "late", "snapshots", "complete", "timed_out", "evicted")


class SnapshotAggregator:
    """Turns per-NIC frames into :class:`Snapshot` s (see module docstring).

    nic_map: :class:`wi2sar.runtime.nicmap.NicMap`; layout: :class:`wi2sar.array.layout.Layout`;
    accept: None (every transmitter), a container of 6-byte MACs (e.g. ``TargetRegistry.proven``), or a
    predicate; own_macs: extra MACs whose frames are echoes (the NIC map's BSSIDs are always included).
    """

    def __init__(self, nic_map, layout, timeout_s: float = 0.05,
                 accept: Container[bytes] | Callable[[bytes], bool] | None = None, own_macs=(),
                 max_pending: int = 4096, max_done: int = 8192, done_window_s: float = 2.0):
        pos = nic_map.antenna_positions(layout)
        self.n = layout.n
        self.nic_ids = nic_map.ids
        self._nic_bit = {nid: 1 << k for k, nid in enumerate(self.nic_ids)}
        self._pos = pos
        self._all = (1 << len(self.nic_ids)) - 1
        self.timeout_s = float(timeout_s)
        self.own = frozenset(own_macs) | nic_map.own_macs()
        if accept is None or callable(accept):
            self._accept = accept
        else:
            self._accept = accept.__contains__
        self.max_pending, self.max_done, self.done_window_s = max_pending, max_done, done_window_s
        self._pending: dict[tuple[bytes, int], list] = {}  # key -> [t0, rss, nic bits, freq]; insertion order
        self._done: dict[tuple[bytes, int], float] = {}  # emitted keys -> t0 (late copies are dropped)
        self.now = float("-inf")
        self._next_check = float("-inf")
        self._check_every = self.timeout_s / 4
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.nic_frames = dict.fromkeys(self.nic_ids, 0)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def push(self, nic_id: str, t_s: float, frame: Frame) -> list[Snapshot]:
        """Add one frame heard by NIC ``nic_id`` at ``t_s``; returns the snapshots it completes or times out.

        Timed-out keys are checked every timeout/4 of stream time, so a partial snapshot leaves at most
        1.25 x timeout after its first frame.
        """
        c = self.counters
        c["frames"] += 1
        if t_s > self.now:
            self.now = t_s
            if t_s >= self._next_check:
                self._next_check = t_s + self._check_every
                out = self._expire(t_s)
            else:
                out = []
        else:
            out = []
        ta = frame.ta
        if ta is None:
            c["no_ta"] += 1
            return out
        seq = frame.seq
        if seq is None:
            c["no_seq"] += 1
            return out
        if frame.bad_fcs:
            c["bad_fcs"] += 1
            return out
        if ta in self.own:
            c["echo"] += 1
            return out
        chains = frame.chains
        if not chains:
            c["no_signal"] += 1
            return out
        acc = self._accept
        if acc is not None and not acc(ta):
            c["stranger"] += 1
            return out
        bit = self._nic_bit.get(nic_id)
        if bit is None:
            c["unknown_nic"] += 1
            return out
        key = (ta, seq)
        pend = self._pending
        e = pend.get(key)
        if e is None:
            if key in self._done:
                c["late"] += 1
                return out
            e = pend[key] = [t_s, [NAN] * self.n, 0, frame.freq_mhz]
            if len(pend) > self.max_pending:
                k0 = next(iter(pend))
                c["evicted"] += 1
                out.append(self._emit(k0, pend.pop(k0)))
        elif e[2] & bit:
            c["retry"] += 1
            return out
        c["accepted"] += 1
        self.nic_frames[nic_id] += 1
        bits = e[2] = e[2] | bit
        rss, pos = e[1], self._pos[nic_id]
        for ant, dbm in chains:
            p = pos.get(ant)
            if p is not None and rss[p] != rss[p]:
                rss[p] = float(dbm)
        if bits == self._all:
            del pend[key]
            out.append(self._emit(key, e))
        return out

    def flush(self, t_s: float | None = None) -> list[Snapshot]:
        """Emit what has timed out by ``t_s`` (everything pending when t_s is None, e.g. at end of replay)."""
        if t_s is None:
            items = list(self._pending.items())
            self._pending.clear()
            return [self._emit(k, e) for k, e in items]
        if t_s > self.now:
            self.now = t_s
        return self._expire(self.now)

    def _expire(self, now: float) -> list[Snapshot]:
        out = []
        limit = now - self.timeout_s
        p = self._pending
        while p:
            k = next(iter(p))
            if p[k][0] > limit:
                break
            out.append(self._emit(k, p.pop(k)))
        d = self._done
        if d:
            lim = now - self.done_window_s
            while d:
                k = next(iter(d))
                if d[k] >= lim and len(d) <= self.max_done:
                    break
                del d[k]
        return out

    def _emit(self, key, e) -> Snapshot:
        c = self.counters
        complete = e[2] == self._all
        c["snapshots"] += 1
        c["complete" if complete else "timed_out"] += 1
        d = self._done
        d[key] = e[0]
        if len(d) > self.max_done:
            del d[next(iter(d))]
        rss = np.array(e[1])
        return Snapshot(key[0], key[1], e[0], rss, rss == rss, complete, e[2].bit_count(), e[3])
