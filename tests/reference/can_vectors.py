"""Decode vectors from cantools, the independent DBC implementation.

Usage: can_vectors.py DBC N SEED
  -> JSON {"dropped_val": [signal names of VAL_ entries cantools refused],
           "vectors": [{id, extended, data (hex), signals {name: physical value}}]}
For every message, N random frames: random payload bytes for plain messages; for multiplexed
ones a random valid multiplexor value and random raw values of that page's signals, encoded by
cantools. Then cantools decodes (scaling on, choices off).
"""
import json
import random
import re
import sys

import cantools

path, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rng = random.Random(seed)
text = open(path, encoding="cp1252").read()
dropped = []
try:
    db = cantools.database.load_string(text, "dbc", strict=False)
except Exception as e:  # cantools refuses VAL_ entries of signals that do not exist
    names = re.findall(r"VAL_ (\d+) (\w+)", str(e))
    for mid, name in names:
        dropped.append(name)
        text = re.sub(rf"^VAL_ {mid} {name} .*$", "", text, flags=re.M)
    db = cantools.database.load_string(text, "dbc", strict=False)


def raw_range(s):
    if s.is_signed:
        return -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    return 0, (1 << s.length) - 1


out = []
for msg in db.messages:
    if msg.length > 8:
        continue
    mux = [s for s in msg.signals if s.is_multiplexer]
    for _ in range(n):
        if mux:
            m = mux[0]
            ids = sorted({i for s in msg.signals for i in (s.multiplexer_ids or [])})
            choice = rng.choice(ids)
            raw = {m.name: choice}
            for s in msg.signals:
                if s is m or (s.multiplexer_ids and choice not in s.multiplexer_ids):
                    continue
                lo, hi = raw_range(s)
                raw[s.name] = rng.randint(lo, hi)
            data = msg.encode(raw, scaling=False, strict=False)
        else:
            data = bytes(rng.getrandbits(8) for _ in range(msg.length))
        values = msg.decode(data, decode_choices=False, scaling=True)
        out.append({
            "id": msg.frame_id,
            "extended": msg.is_extended_frame,
            "data": data.hex().upper(),
            "signals": {k: float(v) for k, v in values.items()},
        })
print(json.dumps({"dropped_val": dropped, "vectors": out}))
