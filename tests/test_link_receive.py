"""The link reads a TCP autopilot's bytes at once: the same messages, in the same order, as pymavlink's recv_msg
(bytes that are not MAVLink come in other pieces: the same bytes)."""

from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from wi2sar.flight.link import AutopilotLink  # noqa: E402


def _stream() -> list[bytes]:
    """An autopilot's bytes in uneven pieces: messages, non-MAVLink bytes, a message split across two sends."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mav.heartbeat_encode(2, 3, 81, 4, 4), mav.attitude_encode(1000, 0.1, -0.2, 1.5, 0.0, 0.0, 0.0),
            mav.global_position_int_encode(1000, 473977000, 85456000, 498000, 10000, 1, 2, 3, 9000),
            mav.statustext_encode(6, b"EKF3 IMU0 is using GPS"), mav.sys_status_encode(*([0] * 13))]
    packed = [m.pack(mav) for m in msgs]
    garbage = bytes([0xFD, 1, 2, 3, 4, 5]) + b"Init ArduCopter V4.6.2\n"
    split = packed[2]
    return [packed[0] + packed[1], garbage + split[:7], split[7:] + b"".join(packed[3:]), b"".join(packed)]


def test_tcp_messages_read_at_once_equal_recv_msg():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(2)
    port = srv.getsockname()[1]
    bulk = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}")
    ref = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}")
    peers = [srv.accept()[0], srv.accept()[0]]
    link = AutopilotLink(bulk, clock=lambda: 0.0)
    got, want = [], []
    try:
        for piece in _stream():
            for p in peers:
                p.sendall(piece)
            time.sleep(0.05)  # loopback: both copies have arrived
            got += list(link._received(0.0))
            while (m := ref.recv_msg()) is not None:
                want.append(m)
    finally:
        for s in (*peers, srv):
            s.close()
        bulk.close()
        ref.close()

    def seen(ms):  # the messages, and the bytes that were not MAVLink (in pieces as the reads cut them)
        good = [(m.get_type(), bytes(m.get_msgbuf())) for m in ms if m.get_type() != "BAD_DATA"]
        return good, b"".join(bytes(m.data) for m in ms if m.get_type() == "BAD_DATA")

    assert seen(got) == seen(want)
    assert [t for t, _ in seen(got)[0]].count("GLOBAL_POSITION_INT") == 2  # the split message too
    assert seen(got)[1].endswith(b"Init ArduCopter V4.6.2\n")
    assert bulk.messages["GLOBAL_POSITION_INT"].lat == ref.messages["GLOBAL_POSITION_INT"].lat  # posted alike
