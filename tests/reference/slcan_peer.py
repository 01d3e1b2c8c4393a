"""python-can's slcan interface as the host of the bench's virtual adapter (a pty).

  slcan_peer.py send LINK          sends a fixed set of frames, then malformed lines; prints them
  slcan_peer.py receive LINK N DBC receives N frames, decodes them with cantools; prints them
  slcan_peer.py stall LINK A P B   reads A s, stops reading P s, reads B s more; prints the
                                   counters (first 4 data bytes, little-endian) it got per phase
  slcan_peer.py reopen LINK A P B  reads A s, closes, is gone P s, opens again and reads B s
  slcan_peer.py fdsend LINK        sends a classic frame and three CAN FD frames; prints them
  slcan_peer.py fdrecv LINK N      receives N frames (FD or not); prints them
"""
import json
import sys
import time

import can
import cantools

mode, link = sys.argv[1], sys.argv[2]
bus = can.Bus(interface="slcan", channel=link, sleep_after_open=0, bitrate=1000000)
out = []
if mode == "send":
    frames = [
        can.Message(arbitration_id=0x123, data=[1, 2, 3], is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=list(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=[0xDE, 0xAD], is_extended_id=True),
        can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x000, data=[], is_extended_id=False),
    ]
    for i in range(50):
        frames.append(can.Message(arbitration_id=0x100 + i, data=[i, 255 - i], is_extended_id=False))
    for m in frames:
        bus.send(m)
        out.append({"id": m.arbitration_id, "ext": m.is_extended_id, "rtr": m.is_remote_frame,
                    "dlc": m.dlc, "data": bytes(m.data).hex().upper()})
    # Bad input, straight on the serial line: the adapter must count it and carry on.
    ser = bus.serialPortOrig
    for junk in [b"tXYZ1\r", b"t12\r", b"t1239\r", b"Q\x01\x02\r", b"x" * 200 + b"\r"]:
        ser.write(junk)
    ser.flush()
    bus.send(can.Message(arbitration_id=0x321, data=[9], is_extended_id=False))
    out.append({"id": 0x321, "ext": False, "rtr": False, "dlc": 1, "data": "09"})
    time.sleep(0.3)
elif mode == "receive":
    n, dbc = int(sys.argv[3]), sys.argv[4]
    db = cantools.database.load_file(dbc)
    deadline = time.time() + 20
    while len(out) < n and time.time() < deadline:
        m = bus.recv(timeout=0.5)
        if m is None:
            continue
        rec = {"id": m.arbitration_id, "data": bytes(m.data).hex().upper(), "t": m.timestamp}
        try:
            rec["signals"] = {k: float(v) for k, v in
                              db.decode_message(m.arbitration_id, m.data, decode_choices=False).items()}
        except Exception as e:
            rec["error"] = str(e)
        out.append(rec)
elif mode == "fdsend":
    # CAN FD frames as python-can writes them (d/b/D/B lines), after a classic one.
    frames = [
        can.Message(arbitration_id=0x100, data=[1], is_extended_id=False),
        can.Message(arbitration_id=0x123, data=list(range(12)), is_fd=True, bitrate_switch=True,
                    is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=[0x5A] * 64, is_fd=True, bitrate_switch=False,
                    is_extended_id=True),
        can.Message(arbitration_id=0x7FF, data=[9] * 20, is_fd=True, bitrate_switch=True,
                    is_extended_id=False),
    ]
    for m in frames:
        bus.send(m)
        out.append({"id": m.arbitration_id, "ext": m.is_extended_id, "fd": m.is_fd,
                    "brs": m.bitrate_switch, "data": bytes(m.data).hex().upper()})
    time.sleep(0.3)
elif mode == "fdrecv":
    n = int(sys.argv[3])
    deadline = time.time() + 10
    while len(out) < n and time.time() < deadline:
        m = bus.recv(timeout=0.2)
        if m is not None:
            out.append({"id": m.arbitration_id, "ext": m.is_extended_id, "fd": m.is_fd,
                        "brs": m.bitrate_switch, "data": bytes(m.data).hex().upper()})
elif mode == "reopen":
    a, p, b = (float(x) for x in sys.argv[3:6])
    phases = {"before": [], "after": []}
    for phase, secs in (("before", a), ("after", b)):
        end = time.time() + secs
        while time.time() < end:
            m = bus.recv(timeout=0.05)
            if m is not None:
                phases[phase].append(int.from_bytes(bytes(m.data[:4]), "little"))
        if phase == "before":
            bus.shutdown()  # closes the channel (C) and the port: the host is gone
            time.sleep(p)
            bus = can.Bus(interface="slcan", channel=link, sleep_after_open=0, bitrate=1000000)
    out = {k: {"n": len(v), "first": v[:1], "last": v[-1:]} for k, v in phases.items()}
elif mode == "stall":
    a, p, b = (float(x) for x in sys.argv[3:6])
    phases = {"before": [], "after": []}
    end = time.time() + a
    while time.time() < end:
        m = bus.recv(timeout=0.05)
        if m is not None:
            phases["before"].append(int.from_bytes(bytes(m.data[:4]), "little"))
    time.sleep(p)  # the host stops reading: the pty's buffer fills, then the adapter's queue
    end = time.time() + b
    while time.time() < end:
        m = bus.recv(timeout=0.05)
        if m is not None:
            phases["after"].append(int.from_bytes(bytes(m.data[:4]), "little"))
    out = {k: {"n": len(v), "first": v[:1], "last": v[-1:]} for k, v in phases.items()}
bus.shutdown()
print(json.dumps(out))
