"""``wi2sar capture``: read captures through the onboard parser, build RSS snapshots, or capture live."""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger("wi2sar.capture")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("capture", help="parse pcap/pcapng or live monitor frames; RSS snapshots", description=__doc__)
    cs = p.add_subparsers(dest="capture_cmd", metavar="ACTION", required=True)
    r = cs.add_parser("read", help="one record per frame: ta, seq, freq_mhz, signal_dbm, chains (or error)")
    r.add_argument("files", nargs="+", metavar="FILE")
    r.add_argument("--jsonl", action="store_true", help="one JSON object per frame on stdout")
    r.set_defaults(func=_read)
    s = cs.add_parser("snapshots", help="per-MPDU RSS snapshots (JSON lines) from per-NIC captures")
    s.add_argument("files", nargs="+", metavar="[NIC=]FILE",
                   help="capture files; NIC=FILE forces the NIC, else the pcapng interface name is looked up")
    s.add_argument("--layout", required=True, help="antenna layout (tags TR<nic>_<chain>)")
    s.add_argument("--nic-map", required=True, help="NIC map TOML (runtime/nicmap.example.toml)")
    s.add_argument("--timeout-ms", type=float, default=50.0, help="emit a partial snapshot after this long")
    s.add_argument("--target", action="append", default=[], help="only this transmitter MAC (repeatable)")
    s.add_argument("--speed", type=float, default=None, help="replay at this multiple of recorded speed")
    s.set_defaults(func=_snapshots)
    lv = cs.add_parser("live", help="AF_PACKET capture on the monitor interfaces of a NIC map (needs root)")
    lv.add_argument("--nic-map", required=True)
    lv.add_argument("--layout", required=True)
    lv.add_argument("--duration-s", type=float, default=None)
    lv.add_argument("--timeout-ms", type=float, default=50.0)
    lv.add_argument("--target", action="append", default=[])
    lv.add_argument("--ring", help="directory for the pcapng ring of target frames")
    lv.set_defaults(func=_live)


def _frame_json(f) -> dict:
    return {"ta": f.ta_str, "seq": f.seq, "freq_mhz": f.freq_mhz, "signal_dbm": f.signal_dbm,
            "chains": [list(c) for c in f.chains], "type_subtype": f"0x{f.type_subtype:04x}", "retry": f.retry,
            "eapol": f.eapol is not None}


def _read(args) -> int:
    from wi2sar.runtime.capture import parse_sources, replay

    n = bad = 0
    for src in parse_sources(args.files):
        for ev in replay([src]):
            n += 1
            if args.jsonl:
                d = {"file": str(src.path), "frame": ev.index}
                if ev.frame is None:
                    d["error"] = ev.error
                else:
                    d.update(_frame_json(ev.frame))
                sys.stdout.write(json.dumps(d) + "\n")
            elif ev.frame is None:
                print(f"{src.path}:{ev.index}: error: {ev.error}")
            else:
                f = ev.frame
                print(f"{src.path}:{ev.index}: {f.ta_str or '-':17} seq={f.seq} freq={f.freq_mhz} "
                      f"signal={f.signal_dbm} chains={list(f.chains)}")
            bad += ev.frame is None
    print(f"wi2sar capture read: {n} frames, {bad} rejected", file=sys.stderr)
    return 0


def _setup(args):
    from wi2sar.array.layout import load_layout
    from wi2sar.errors import UserError
    from wi2sar.runtime.aggregate import SnapshotAggregator
    from wi2sar.runtime.frame import mac_bytes
    from wi2sar.runtime.nicmap import load_nic_map

    layout = load_layout(args.layout)
    nmap = load_nic_map(args.nic_map)
    try:
        targets = {mac_bytes(t) for t in args.target} or None
    except ValueError:
        raise UserError(f"--target: expected aa:bb:cc:dd:ee:ff, got {args.target}") from None
    agg = SnapshotAggregator(nmap, layout, timeout_s=args.timeout_ms / 1e3, accept=targets)
    return nmap, agg


def _emit(snaps) -> None:
    for s in snaps:
        sys.stdout.write(json.dumps(s.to_json()) + "\n")


def _snapshots(args) -> int:
    from wi2sar.runtime.capture import parse_sources, replay

    nmap, agg = _setup(args)
    sources = parse_sources(args.files)
    malformed = 0
    iface = nmap.by_monitor() | {i: i for i in nmap.ids}
    for ev in replay(sources, iface, speed=args.speed):
        if ev.frame is None:
            malformed += 1
            continue
        _emit(agg.push(ev.nic_id, ev.t_s, ev.frame))
    _emit(agg.flush())
    print(json.dumps({"malformed": malformed, **agg.counters}), file=sys.stderr)
    return 0


def _live(args) -> int:
    from wi2sar.errors import UserError
    from wi2sar.runtime.capture import LiveCapture
    from wi2sar.runtime.records import PcapngRing

    nmap, agg = _setup(args)
    ifaces = nmap.by_monitor()
    if not ifaces:
        raise UserError(f"{args.nic_map}: no monitor_interface in any [nics.<id>] table")
    ring = PcapngRing(args.ring, list(ifaces)) if args.ring else None
    try:
        with LiveCapture(ifaces) as cap:
            for ev in cap.events(args.duration_s):
                if ev.frame is None:
                    continue
                out = agg.push(ev.nic_id, ev.t_s, ev.frame)
                if ring and agg._accept and ev.frame.ta is not None and agg._accept(ev.frame.ta):
                    ring.write(ev.source, ev.t_s, ev.data)
                _emit(out)
        _emit(agg.flush())
    except KeyboardInterrupt:
        _emit(agg.flush())
    finally:
        if ring:
            ring.close()
    print(json.dumps({"malformed": cap.malformed, **agg.counters}), file=sys.stderr)
    return 0
