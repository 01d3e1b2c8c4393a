"""python-can's Vector ASC and BLF writers and readers, against the bench's.

  asc_peer.py write OUT.asc|OUT.blf   writes a fixed set of frames with can.ASCWriter or
                                      can.BLFWriter (by extension); prints them
  asc_peer.py read IN.asc|IN.blf      reads every frame with can.ASCReader or can.BLFReader
Frames print as {"t": seconds, "id", "ext", "rtr", "err", "data": hex}.
"""
import json
import sys

import can


def rec(m, t0):
    return {"t": round(m.timestamp - t0, 6), "id": m.arbitration_id, "ext": m.is_extended_id,
            "rtr": m.is_remote_frame, "err": m.is_error_frame, "dlc": m.dlc,
            "fd": m.is_fd, "brs": m.bitrate_switch,
            "data": bytes(m.data).hex().upper() if not m.is_remote_frame else ""}


mode, path = sys.argv[1], sys.argv[2]
out = []
if mode == "write":
    w = can.BLFWriter(path) if path.endswith(".blf") else can.ASCWriter(path)
    t0 = 1700000000.0
    msgs = [
        can.Message(timestamp=t0 + 0.000, arbitration_id=0x123, data=[0x11, 0x22], is_extended_id=False),
        can.Message(timestamp=t0 + 0.001, arbitration_id=0x18FEF100, data=list(range(8)), is_extended_id=True),
        can.Message(timestamp=t0 + 0.002, arbitration_id=0x321, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(timestamp=t0 + 0.003, arbitration_id=0x7FF, data=[], is_extended_id=False),
        can.Message(timestamp=t0 + 0.0045, arbitration_id=0x1ABCDEF0, data=[0xDE, 0xAD], is_extended_id=True),
        can.Message(timestamp=t0 + 0.005, arbitration_id=0x124, data=list(range(12)), is_fd=True,
                    bitrate_switch=True, is_extended_id=False),
        can.Message(timestamp=t0 + 0.006, arbitration_id=0x18DAF110, data=[0x77] * 64, is_fd=True,
                    bitrate_switch=False, is_extended_id=True),
    ]
    for m in msgs:
        w.on_message_received(m)
        out.append(rec(m, t0))
    w.stop()
else:
    msgs = list(can.BLFReader(path) if path.endswith(".blf") else can.ASCReader(path))
    t0 = msgs[0].timestamp if msgs else 0.0
    out = [rec(m, t0) for m in msgs]
print(json.dumps(out))
