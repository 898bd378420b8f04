"""Reads a .tlog with pymavlink (as MAVExplorer and mavlogdump do) and
prints how many messages of each type it holds, and how many it could not
decode, as JSON. With `--signing-key HEX` pymavlink checks every frame's
signature with the key (unsigned frames refused), and the counts of good
and bad signatures and of unsigned frames are printed too, per sender.
"""

import argparse
import json
import os
import sys

os.environ["MAVLINK20"] = "1"  # before the import: MAVLink 2
from pymavlink import mavutil  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("tlog")
    parser.add_argument("--signing-key", help="hex: accept only frames signed with it")
    args = parser.parse_args()
    log = mavutil.mavlink_connection(args.tlog)
    if args.signing_key:
        # Timestamp 0: the log is read after the flight, and every stream
        # in it is older than a minute by then.
        log.setup_signing(bytes.fromhex(args.signing_key), sign_outgoing=False, initial_timestamp=0)
    counts = {}
    last_time = 0.0
    backwards = 0
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        kind = msg.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        if args.signing_key and kind != "BAD_DATA":
            sender = "signed_by_%d_%d" % (msg.get_srcSystem(), msg.get_srcComponent())
            counts[sender] = counts.get(sender, 0) + 1
        stamp = getattr(msg, "_timestamp", 0.0)
        if stamp < last_time:
            backwards += 1
        last_time = stamp
    counts["timestamps_backwards"] = backwards
    counts["last_timestamp"] = last_time
    if args.signing_key:
        signing = log.mav.signing
        counts["good_signatures"] = signing.goodsig_count
        counts["bad_signatures"] = signing.badsig_count
        counts["unsigned"] = signing.unsigned_count
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
