"""A ground station written with pymavlink, an independent MAVLink
implementation: it decodes the SITL vehicle's frames (heartbeat, the UAV's
LOCAL_POSITION_NED and the target's GLOBAL_POSITION_INT), then takes the vehicle out of OFFBOARD
with a COMMAND_LONG of its own encoding, and prints what it saw as JSON.
"""

import argparse
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"  # before the import: speak MAVLink 2
from pymavlink import mavutil  # noqa: E402

PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODE_POSCTL = 3


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--after", type=float, default=2.0, help="seconds in OFFBOARD before the switch")
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--signing-key", help="hex: sign everything, accept only frames signed with it")
    args = parser.parse_args()

    link = mavutil.mavlink_connection(args.connect, source_system=255, source_component=190)
    if args.signing_key:
        link.setup_signing(bytes.fromhex(args.signing_key), sign_outgoing=True, link_id=7)
    seen = {"px4_heartbeats": 0, "uav_positions": 0, "target_positions": 0, "bad_data": 0}
    offboard_since = None
    sent = False
    ack = None
    last_heartbeat = 0.0
    deadline = time.time() + args.timeout
    while time.time() < deadline:
        if time.time() - last_heartbeat > 0.2:
            link.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_heartbeat = time.time()
        msg = link.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        kind = msg.get_type()
        source = msg.get_srcSystem()
        if kind == "BAD_DATA":
            seen["bad_data"] += 1
        elif kind == "HEARTBEAT" and source == 1:
            if msg.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4:
                seen["px4_heartbeats"] += 1
            if (msg.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD and offboard_since is None:
                offboard_since = time.time()
        elif kind == "LOCAL_POSITION_NED" and source == 1:
            seen["uav_positions"] += 1
        elif kind == "GLOBAL_POSITION_INT" and source == 2:
            seen["target_positions"] += 1
        elif kind == "COMMAND_ACK" and sent and msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
            ack = msg.result
            break
        if offboard_since is not None and not sent and time.time() - offboard_since >= args.after:
            link.mav.command_long_send(
                1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_POSCTL, 0, 0, 0, 0, 0,
            )
            sent = True
    seen["sent_set_mode"] = sent
    seen["ack_result"] = ack
    signing = link.mav.signing
    if args.signing_key:
        seen["good_signatures"] = signing.goodsig_count
        seen["bad_signatures"] = signing.badsig_count
        seen["unsigned"] = signing.unsigned_count
    print(json.dumps(seen))
    return 0 if ack is not None else 1


if __name__ == "__main__":
    sys.exit(main())
