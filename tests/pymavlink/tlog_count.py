"""Reads a .tlog with pymavlink (as MAVExplorer and mavlogdump do) and
prints how many messages of each type it holds, and how many it could not
decode, as JSON.
"""

import json
import os
import sys

os.environ["MAVLINK20"] = "1"  # before the import: MAVLink 2
from pymavlink import mavutil  # noqa: E402


def main():
    log = mavutil.mavlink_connection(sys.argv[1])
    counts = {}
    last_time = 0.0
    backwards = 0
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        kind = msg.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        stamp = getattr(msg, "_timestamp", 0.0)
        if stamp < last_time:
            backwards += 1
        last_time = stamp
    counts["timestamps_backwards"] = backwards
    counts["last_timestamp"] = last_time
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
