"""Snapshot aggregation replaying real 802.11 frames as if heard by five NICs (losses, retries, reordering)."""

import random

import numpy as np
import pytest

from wi2sar.array.layout import load_layout
from wi2sar.errors import UserError
from wi2sar.runtime.aggregate import SnapshotAggregator
from wi2sar.runtime.frame import mac_bytes
from wi2sar.runtime.nicmap import Nic, NicMap, from_dict
from wi2sar.runtime.pcap import read_frames
from wi2sar.runtime.radiotap import encode_header, parse_frame, parse_header

AP_MAC = mac_bytes("02:00:00:00:00:01")


def _real_mpdus(captures):
    """Unique (ta, seq) MPDUs of a real capture, radiotap and FCS stripped."""
    seen, out = set(), []
    for r in read_frames(captures / "aircrack-ng" / "test1.pcap"):
        f = parse_frame(r.data)
        if f.ta is None or f.seq is None or (f.ta, f.seq) in seen:
            continue
        seen.add((f.ta, f.seq))
        h = parse_header(r.data)
        out.append((f.ta, f.seq, r.data[h.it_len:len(r.data) - (4 if h.flags & 0x10 else 0)]))
    return out


@pytest.fixture
def setup(root, captures):
    layout = load_layout(root / "lenses" / "layouts" / "paper-2024.json")
    nic_ids = list(dict.fromkeys(layout.nics))
    assert len(nic_ids) == 5
    # NIC 2 is wired with its chains swapped: radiotap antenna 0 feeds layout chain 2
    nmap = NicMap(tuple(Nic(n, None, None, AP_MAC if k == 0 else None, (2, 1) if k == 2 else (1, 2))
                        for k, n in enumerate(nic_ids)))
    return layout, nmap, _real_mpdus(captures)


def test_five_nic_replay_every_snapshot(setup):
    layout, nmap, mpdus = setup
    rng = random.Random(5)
    assert len(mpdus) > 100
    timeout = 0.02
    events, expected = [], {}
    for k, (ta, seq, mpdu) in enumerate(mpdus):
        t0 = 1000.0 + k * 0.003
        want = np.full(layout.n, np.nan)
        heard = 0
        for nic in nmap.nics:
            if rng.random() < 0.15:  # this NIC lost the MPDU entirely
                continue
            chains = []
            for ant, ch in enumerate(nic.chains):
                if rng.random() < 0.2:  # this chain reported no energy (omitted or -128)
                    if rng.random() < 0.5:
                        chains.append((ant, -128))
                    continue
                dbm = rng.randint(-95, -30)
                chains.append((ant, dbm))
                want[layout.tags.index(f"{nic.id}_{ch}")] = dbm
            if not any(d != -128 for _a, d in chains):
                continue  # nothing measurable from this NIC: the aggregator must not count it
            heard += 1
            t = t0 + rng.uniform(0, 0.008)  # per-NIC delivery jitter: reorders keys across NICs
            buf = encode_header(2437, max(d for _a, d in chains), tuple(chains)) + mpdu
            events.append((t, nic.id, buf))
            if rng.random() < 0.2:  # a retry of the same MPDU heard by the same NIC, other RSS: ignored
                retry = bytearray(mpdu)
                retry[1] |= 0x08
                events.append((t + 0.001, nic.id, encode_header(2437, -20, ((0, -20), (1, -21))) + bytes(retry)))
        if heard:
            expected[(ta, seq)] = (want, heard == 5, heard)
        if rng.random() < 0.3:  # the AP's own transmission echoed without signal, and with our BSSID
            events.append((t0, nmap.nics[1].id, encode_header(2437) + mpdu))
            echo = bytearray(mpdu)
            echo[10:16] = AP_MAC
            events.append((t0, nmap.nics[3].id, encode_header(2437, -10, ((0, -10),)) + bytes(echo)))
    events.sort(key=lambda e: e[0])
    agg = SnapshotAggregator(nmap, layout, timeout_s=timeout)
    snaps = []
    for t, nic, buf in events:
        snaps += agg.push(nic, t, parse_frame(buf))
    snaps += agg.flush()
    got = {(s.ta, s.seq): s for s in snaps}
    assert len(got) == len(snaps) == len(expected)
    for key, (want, complete, heard) in expected.items():
        s = got[key]
        np.testing.assert_array_equal(s.rss_dbm, want)
        assert (s.mask == ~np.isnan(want)).all()
        assert s.complete == complete and s.n_nics == heard and s.freq_mhz == 2437
    c = agg.counters
    assert c["complete"] == sum(v[1] for v in expected.values()) > 0
    assert c["timed_out"] == len(expected) - c["complete"] > 0
    assert c["retry"] + c["late"] > 0 and c["no_signal"] > 0 and c["echo"] > 0
    assert agg.pending == 0


def test_strangers_and_flood_bounded(setup):
    layout, nmap, mpdus = setup
    victim = mpdus[0][0]
    agg = SnapshotAggregator(nmap, layout, timeout_s=0.05, accept={victim}, max_pending=64)
    out = []
    for k, (_ta, _seq, mpdu) in enumerate(mpdus * 20):
        buf = bytearray(mpdu)
        buf[10:16] = k.to_bytes(6, "big")  # a new stranger MAC every frame
        out += agg.push(nmap.nics[0].id, k * 1e-4, parse_frame(encode_header(2437, -50, ((0, -50),)) + bytes(buf)))
    assert out == [] and agg.pending == 0 and agg.counters["stranger"] == len(mpdus) * 20
    open_agg = SnapshotAggregator(nmap, layout, timeout_s=10.0, max_pending=64)
    for k in range(5000):
        buf = bytearray(mpdus[1][2])
        buf[10:16] = k.to_bytes(6, "big")
        open_agg.push(nmap.nics[0].id, k * 1e-4, parse_frame(encode_header(2437, -50, ((0, -50),)) + bytes(buf)))
        assert open_agg.pending <= 64 and len(open_agg._done) <= open_agg.max_done
    assert open_agg.counters["evicted"] == 5000 - 64


def test_nic_map_must_cover_layout(setup):
    layout, nmap, _ = setup
    with pytest.raises(UserError, match="TR60"):
        SnapshotAggregator(NicMap(nmap.nics[:4], "map.toml"), layout)
    with pytest.raises(UserError, match="mac"):
        from_dict({"nics": {"TR4c": {"mac": "zz"}}}, "map.toml")
