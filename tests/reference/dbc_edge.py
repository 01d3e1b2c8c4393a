"""cantools' answers for the edge cases of real DBC files (bench-server/tests/dbc_edge.rs).

Usage: dbc_edge.py DBC ENCODING < requests.json
  requests: {"decode": ["ID#DATA", ...], "encode": [[message, {signal: value}], ...]}
  -> {"decode": [{signal: value}], "encode": ["ID#DATA"]}
Values are exact: integers as JSON integers, floats as floats. A 29-bit id without the extended
flag (bit 31), which cantools refuses, is given the flag first: the bench's documented reading.
"""
import json
import re
import sys

import cantools

path, encoding = sys.argv[1], sys.argv[2]
text = open(path, encoding=encoding).read()
for m in re.finditer(r"^BO_ (\d+) ", text, flags=re.M):
    v = int(m.group(1))
    if 0x7FF < v < (1 << 31):
        text = re.sub(rf"\b{v}\b", str(v | 1 << 31), text)
db = cantools.database.load_string(text, "dbc", strict=False)
req = json.load(sys.stdin)
out = {"decode": [], "encode": []}
for frame in req["decode"]:
    fid, data = frame.split("#", 1)
    if data.startswith("#"):  # an FD frame: `##F` and its flags nibble
        data = data[2:]
    # 8 hex digits: an extended id (cantools keys those with bit 31).
    try:
        msg = db.get_message_by_frame_id(int(fid, 16) | (1 << 31 if len(fid) == 8 else 0))
    except KeyError:
        # A J1939 group from another source or priority: cantools' PGN of the id.
        pgn = cantools.j1939.pgn_from_frame_id(int(fid, 16))
        msg = next(m for m in db.messages if m.protocol == "j1939"
                   and cantools.j1939.pgn_from_frame_id(m.frame_id) == pgn)
    vals = msg.decode(bytes.fromhex(data), decode_choices=False, scaling=True)
    out["decode"].append({k: v for k, v in vals.items()})
for name, sigs in req["encode"]:
    msg = db.get_message_by_name(name)
    full = {s.name: 0 for s in msg.signals}
    full.update(sigs)
    data = msg.encode(full, scaling=True, strict=False)
    fid = msg.frame_id
    # An FD message is an FD frame with the bit-rate switch (candump's `##1`), as the bench sends.
    sep = "##1" if msg.is_fd else "#"
    out["encode"].append(("%08X" if msg.is_extended_frame else "%03X") % fid + sep + data.hex().upper())
print(json.dumps(out))
