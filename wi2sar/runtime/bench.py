"""``wi2sar bench parser``: radiotap parse and parse + aggregate throughput vs scapy and dpkt (same run), and
memory under a flood of strangers. Frames are iwlwifi-style (TSFT, flags, channel, combined signal, two
per-chain namespaces) QoS data MPDUs from phones, written to a pcapng with one interface per NIC.
"""

from __future__ import annotations

import io
import os
import random
import resource
import struct
import sys
import time

from wi2sar.runtime import pcap
from wi2sar.runtime.aggregate import SnapshotAggregator
from wi2sar.runtime.nicmap import Nic, NicMap
from wi2sar.runtime.radiotap import encode_header, parse_frame

NICS = ("TR4c", "TR6c", "TR8c", "TRc0", "TR60")


def _mpdu(ta: bytes, seq: int, bssid: bytes, payload: int = 60) -> bytes:
    return (b"\x88\x01\x2c\x00" + bssid + ta + bssid + struct.pack("<H", (seq & 0xFFF) << 4) + b"\x00\x00"
            + b"\xaa\xaa\x03\x00\x00\x00\x08\x00" + bytes(payload))


def _stream(n_mpdus: int, rng: random.Random, phones: list[bytes], bssid: bytes):
    """(nic index, t_s, bytes) for n_mpdus MPDUs heard by all five NICs (some chains missing)."""
    t = 1.7e9
    for k in range(n_mpdus):
        ta = phones[k % len(phones)]
        m = _mpdu(ta, k, bssid)
        t += 0.0005
        for i in range(len(NICS)):
            a, b = rng.randint(-90, -40), rng.randint(-90, -40)
            chains = ((0, a), (1, b)) if rng.random() > 0.1 else ((0, a),)
            yield i, t + i * 1e-5, encode_header(5180, max(a, b), chains, tsft_us=k, flags=0) + m


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _layout():
    import numpy as np

    from wi2sar.array.layout import Layout

    tags = tuple(f"{n}_{c}" for n in NICS for c in (1, 2))
    return Layout(tags, np.linspace(0, 300, 10), np.full(10, 30.0), tuple(t.split("_")[0] for t in tags),
                  tuple(int(t.split("_")[1]) for t in tags), "bench")


def _time(fn):
    """Run fn once; (result, CPU seconds of this single-threaded process, wall seconds).

    Throughput is reported per CPU second (one core) because the wall clock of a shared machine mostly
    measures other people's jobs; wall-clock figures are reported beside it."""
    c0, t0 = time.process_time(), time.perf_counter()
    n = fn()
    return n, time.process_time() - c0, time.perf_counter() - t0


def run(args) -> dict:
    quick = bool(getattr(args, "quick", False))
    n_mpdus = 8_000 if quick else 60_000  # x5 NICs frames
    n_flood = 100_000 if quick else 1_000_000
    rng = random.Random(0)
    bssid = bytes.fromhex("020000000001")
    phones = [bytes.fromhex(f"02aabbcc00{i:02x}") for i in range(3)]
    buf = io.BytesIO()
    pcap.write_pcapng(buf, list(NICS), _stream(n_mpdus, rng, phones, bssid))
    data = buf.getvalue()
    recs = list(pcap.iter_bytes(data))
    n = len(recs)
    print(f"bench parser: {n} frames, {len(data) / 2**20:.1f} MiB pcapng", file=sys.stderr)

    def ours_read_parse():
        k = 0
        for r in pcap.iter_bytes(data):
            parse_frame(r.data)
            k += 1
        return k

    def ours_parse_only():
        for r in recs:
            parse_frame(r.data)
        return n

    _, dt_read, wall_read = _time(ours_read_parse)
    _, dt_parse, _w = _time(ours_parse_only)

    nmap = NicMap(tuple(Nic(x, None, x, bssid if i == 0 else None) for i, x in enumerate(NICS)))
    layout = _layout()

    def ours_aggregate():
        agg = SnapshotAggregator(nmap, layout, timeout_s=0.01, accept=set(phones))
        s = 0
        for r in pcap.iter_bytes(data):
            s += len(agg.push(r.iface, r.t_s, parse_frame(r.data)))
        s += len(agg.flush())
        assert s == n_mpdus, (s, n_mpdus)
        return agg.counters["complete"]

    complete, dt_agg, wall_agg = _time(ours_aggregate)

    out = {"frames": n, "ours_read_parse_fps": n / dt_read, "ours_parse_fps": n / dt_parse,
           "ours_parse_aggregate_fps": n / dt_agg, "snapshots_complete": complete,
           "wall_read_parse_fps": n / wall_read, "wall_parse_aggregate_fps": n / wall_agg, "clock": "process_time",
           "targets": {"read_parse_fps": 250_000, "parse_aggregate_fps": 100_000}}

    sub = recs[: min(n, 5_000 if quick else 20_000)]
    sub_scapy = sub[: 500 if quick else 2_000]  # scapy needs ~1.5 ms per frame: a smaller sample
    try:
        from scapy.layers.dot11 import Dot11, RadioTap

        def scapy_parse():
            for r in sub_scapy:
                p = RadioTap(r.data)
                _ = (p.dBm_AntSignal, p.ChannelFrequency, p[Dot11].addr2, p[Dot11].SC)
            return len(sub_scapy)

        _, dt, _w = _time(scapy_parse)
        out["scapy_parse_fps"] = len(sub_scapy) / dt
        out["ratio_vs_scapy"] = out["ours_parse_fps"] / out["scapy_parse_fps"]
    except ImportError:
        out["scapy_parse_fps"] = None
    try:
        import dpkt

        def dpkt_parse():
            for r in sub:
                try:
                    p = dpkt.radiotap.Radiotap(r.data)
                    w = p.data
                    _ = (p.ant_sig, p.channel, getattr(w, "data_frame", None), w.retry)
                except (dpkt.UnpackError, AttributeError, struct.error):
                    pass
            return len(sub)

        _, dt, _w = _time(dpkt_parse)
        out["dpkt_parse_fps"] = len(sub) / dt
        out["ratio_vs_dpkt"] = out["ours_parse_fps"] / out["dpkt_parse_fps"]
    except ImportError:
        out["dpkt_parse_fps"] = None

    # flood: n_flood frames, each from a new stranger MAC, through parse + aggregate
    template = bytearray(encode_header(5180, -60, ((0, -60), (1, -61)), tsft_us=1) + _mpdu(b"\0" * 6, 1, bssid))
    it_len = template[2] | template[3] << 8
    mem = {}
    for mode, accept in (("targets_only", set(phones)), ("accept_all", None)):
        agg = SnapshotAggregator(nmap, layout, timeout_s=0.05, accept=accept, max_pending=4096, max_done=8192)
        rss0 = _rss_mb()
        peak_pending = 0
        t0 = time.process_time()
        for k in range(n_flood):
            template[it_len + 10:it_len + 16] = k.to_bytes(6, "big")
            template[it_len + 22] = (k << 4) & 0xF0
            agg.push(NICS[k % 5], k * 1e-6, parse_frame(bytes(template)))
            if not k & 0xFFFF:
                peak_pending = max(peak_pending, agg.pending)
        dt = time.process_time() - t0
        agg.flush()
        mem[mode] = {"frames": n_flood, "fps_incl_generation": n_flood / dt, "peak_pending": peak_pending,
                     "done_keys": len(agg._done), "rss_growth_mb": _rss_mb() - rss0,
                     "strangers_dropped": agg.counters["stranger"], "evicted": agg.counters["evicted"]}
    out["flood"] = mem
    out["cpu"] = os.cpu_count()
    return out
