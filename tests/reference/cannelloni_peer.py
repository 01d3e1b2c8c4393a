"""A cannelloni UDP peer written from the format spec (doc/udp_format.md of cannelloni), not from
the bench's code: version 2, op code DATA, sequence number, big-endian count; per frame the
big-endian can_id (EFF 0x80000000, RTR 0x40000000), len, data.

  cannelloni_peer.py send PORT_OURS PORT_MINE  from 127.0.0.1:PORT_MINE (as cannelloni sends from
                                             its local port) to 127.0.0.1:PORT_OURS: 3 packets (5
                                             frames), a packet with 2 trailing bytes, one with a
                                             standard id 0xFFF before a good frame, a truncated
                                             one; and a good packet from another port (a stranger)
  cannelloni_peer.py receive PORT_MINE N DBC receives until N frames, decodes them with cantools
"""
import json
import socket
import struct
import sys
import time

import cantools

EFF, RTR = 0x80000000, 0x40000000


def packet(seq, frames):
    """frames: (can_id, data) classic, or (can_id, data, flags) CAN FD: the length byte with
    bit 7 set (CANFD_FRAME), then the flags byte (CANFD_BRS 0x01, CANFD_ESI 0x02)."""
    body = b""
    for f in frames:
        if len(f) == 3:
            cid, data, flags = f
            body += struct.pack(">IBB", cid, 0x80 | len(data), flags) + bytes(data)
        else:
            cid, data = f
            body += struct.pack(">IB", cid, len(data)) + bytes(data)
    return struct.pack(">BBBH", 2, 0, seq, len(frames)) + body


mode = sys.argv[1]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
out = []
if mode == "send":
    port, mine = int(sys.argv[2]), int(sys.argv[3])
    sock.bind(("127.0.0.1", mine))
    packets = [
        [(0x123, [1, 2, 3])],
        [(0x1ABCDEF0 | EFF, [0xAA] * 8), (0x7FF, [])],
        [(0x10 | RTR, []), (0x100, [0xF4, 0x01, 0x00, 0x00])],
    ]
    for seq, frames in enumerate(packets):
        sock.sendto(packet(seq, frames), ("127.0.0.1", port))
        for cid, data in frames:
            out.append({"id": cid & 0x1FFFFFFF, "ext": bool(cid & EFF), "rtr": bool(cid & RTR),
                        "data": bytes(data).hex().upper()})
        time.sleep(0.02)
    # cannelloni keeps the good frames of a bad packet: trailing bytes...
    sock.sendto(packet(3, [(0x124, [4])]) + b"\x00\x00", ("127.0.0.1", port))
    out.append({"id": 0x124, "ext": False, "rtr": False, "data": "04"})
    time.sleep(0.02)
    # ... and a standard frame with a 12-bit id (rejected) before a good one.
    sock.sendto(packet(4, [(0xFFF, [0xFF]), (0x125, [5])]), ("127.0.0.1", port))
    out.append({"id": 0x125, "ext": False, "rtr": False, "data": "05"})
    time.sleep(0.02)
    sock.sendto(b"\x02\x00\x09", ("127.0.0.1", port))  # truncated: must be counted, not crash
    # CAN FD: a 12-byte frame with the bit-rate switch and a 64-byte extended one.
    sock.sendto(packet(5, [(0x130, list(range(12)), 1), (0x18DAF110 | EFF, [0x66] * 64, 0)]),
                ("127.0.0.1", port))
    out.append({"id": 0x130, "ext": False, "rtr": False, "fd": True, "brs": True,
                "data": bytes(range(12)).hex().upper()})
    out.append({"id": 0x18DAF110, "ext": True, "rtr": False, "fd": True, "brs": False,
                "data": (b"\x66" * 64).hex().upper()})
    time.sleep(0.02)
    # A stranger's packet: not the configured peer, ignored.
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.sendto(packet(5, [(0x126, [6])]), ("127.0.0.1", port))
    time.sleep(0.02)
elif mode == "receive":
    port, n, dbc = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    db = cantools.database.load_file(dbc)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(20)
    while len(out) < n:
        p, _ = sock.recvfrom(2048)
        version, op, seq, count = struct.unpack(">BBBH", p[:5])
        i = 5
        for _ in range(count):
            cid, ln = struct.unpack(">IB", p[i:i + 5])
            data = p[i + 5:i + 5 + ln]
            i += 5 + ln
            out.append({"version": version, "op": op, "seq": seq, "id": cid & 0x1FFFFFFF,
                        "signals": {k: float(v) for k, v in
                                    db.decode_message(cid & 0x1FFFFFFF, data, decode_choices=False).items()}})
        assert i == len(p)
print(json.dumps(out))
