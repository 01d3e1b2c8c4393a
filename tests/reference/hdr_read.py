"""Reads the bench's HdrHistogram files with HdrHistogram's own Python implementation (hdrh).

Usage: hdr_read.py FILE.hlog ...  -> JSON {stem: {intervals, count, p50, p99, max, tags}}
Each interval histogram is decoded (V2 compressed, base64) and added into one accumulator.
"""
import json
import os
import sys

from hdrh.histogram import HdrHistogram
from hdrh.log import HistogramLogReader

out = {}
for path in sys.argv[1:]:
    acc = HdrHistogram(1, 10**10, 3)
    reader = HistogramLogReader(path, HdrHistogram(1, 10**9, 2))
    intervals = 0
    while reader.add_next_interval_histogram(acc):
        intervals += 1
    out[os.path.basename(path).rsplit(".", 1)[0]] = {
        "intervals": intervals,
        "count": acc.get_total_count(),
        "p50": acc.get_value_at_percentile(50),
        "p99": acc.get_value_at_percentile(99),
        "max": acc.get_max_value(),
    }
print(json.dumps(out))
