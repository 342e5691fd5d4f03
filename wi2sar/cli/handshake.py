"""``wi2sar handshake FILE --ssid S --passphrase-file P``: which stations proved the PSK (WPA/WPA2 M2 MIC)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("handshake", help="verify captured 4-way handshakes against a passphrase", description=__doc__)
    p.add_argument("file", metavar="FILE", help="pcap/pcapng capture")
    p.add_argument("--ssid", required=True, help="network name (UTF-8)")
    p.add_argument("--passphrase-file", required=True, help="file holding the passphrase (never printed)")
    p.add_argument("--json", action="store_true", help="print a JSON list of {bssid, sta, verified, method}")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from wi2sar.errors import UserError
    from wi2sar.runtime.handshake import capture_frames, key_observations, pmkid_matches, verify
    from wi2sar.runtime.secrets import read_passphrase

    secret = read_passphrase(args.passphrase_file)
    if not Path(args.file).is_file():
        raise UserError(f"{args.file}: capture file not found")
    obs = key_observations(capture_frames(args.file))
    ssid = args.ssid.encode()
    results = verify(obs, ssid, secret.reveal())
    seen = set()
    for bssid, sta, ok in pmkid_matches(obs, ssid, secret.reveal()):
        if (bssid, sta) not in seen:
            seen.add((bssid, sta))
            print(f"wi2sar handshake: PMKID from {bssid} to {sta} {'matches' if ok else 'does not match'} "
                  "(AP side only, not proof of the station)", file=sys.stderr)
    if args.json:
        print(json.dumps([r.to_json() for r in results]))
    else:
        for r in results:
            print(f"{r.bssid} {r.sta} {'VERIFIED' if r.verified else 'not verified'} ({r.method}, {r.m2_count} M2)")
        if not results:
            print("no M2 (station -> AP handshake message 2) in the capture")
    return 0
