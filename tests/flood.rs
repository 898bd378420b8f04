//! A flood on the bridge's own UDP port does not slow the setpoint stream:
//! a peer on another port sends 10⁵ `COMMAND_ACK`s in the vehicle's name in
//! bursts of [`BURST`] (about 20 000 a second, most of the flight long). The
//! route is checked from each frame's header before its payload is decoded,
//! and the driver never waits for frames past the next setpoint, so the
//! stream keeps its rate.

use end_to_end::{bridge_link, fly_vehicle, sitl_to_link, test_options};
use mavlink::dialects::common::{MavCmd, MavResult, COMMAND_ACK_DATA};
use mavlink::MavHeader;
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::link::wire::{encode, MAX_FRAME_LEN};
use mavlink_bridge::MavMessage;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The vehicle has spoken by then.
const AFTER_THE_VEHICLE: std::time::Duration = std::time::Duration::from_millis(500);
/// Frames the flood sends.
const FLOOD_FRAMES: u64 = 100_000;
/// Decisions of the flight: about 9.5 s at the tests' speed-up, so
/// that the flood (5–7 s, longer on a busy machine) ends seconds before
/// the flight does and the bridge reads every frame the kernel queued (a
/// frame still queued when the flight ends is neither refused nor
/// dropped).
const FLIGHT_STEPS: u32 = 40;
/// Frames sent back to back, then [`PAUSE`].
const BURST: u64 = 100;
const PAUSE: std::time::Duration = std::time::Duration::from_millis(5);

/// Datagrams the kernel dropped for full receive buffers, machine-wide
/// (`/proc/net/snmp`, `Udp: … RcvbufErrors`).
fn receive_buffer_drops() -> u64 {
    let snmp = std::fs::read_to_string("/proc/net/snmp").unwrap_or_default();
    let mut udp = snmp.lines().filter(|l| l.starts_with("Udp:"));
    let (Some(names), Some(values)) = (udp.next(), udp.next()) else {
        return 0;
    };
    names
        .split_whitespace()
        .zip(values.split_whitespace())
        .find(|(n, _)| *n == "RcvbufErrors")
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0)
}

#[test]
fn a_flood_from_another_port_neither_slows_the_stream_nor_goes_uncounted() {
    let _one = end_to_end::one_flight_at_a_time();
    let (link, port) = bridge_link();
    let stop = Arc::new(AtomicBool::new(false));
    let mut frame = [0u8; MAX_FRAME_LEN];
    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        result: MavResult::MAV_RESULT_DENIED,
        progress: 0,
        result_param2: 0,
        target_system: 1,
        target_component: 191,
    });
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let n = encode(header, &ack, &mut frame);
    let bytes = frame[..n].to_vec();
    let flag = stop.clone();
    let started = std::time::Instant::now();
    let flood = std::thread::spawn(move || {
        // After the vehicle: a peer that speaks first as the vehicle owns
        // its route (only signing stops that; `routing.rs`).
        std::thread::sleep(AFTER_THE_VEHICLE);
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut sent = 0u64;
        for i in 0..FLOOD_FRAMES {
            if flag.load(Ordering::Relaxed) {
                break;
            }
            if socket.send_to(&bytes, ("127.0.0.1", port)).is_ok() {
                sent += 1;
            }
            if i % BURST == BURST - 1 {
                std::thread::sleep(PAUSE);
            }
        }
        (sent, started.elapsed())
    });
    let drops0 = receive_buffer_drops();
    let vehicle = sitl_to_link(link, port, test_options());
    let report = fly_vehicle(FLIGHT_STEPS, vehicle);
    let flown = started.elapsed();
    stop.store(true, Ordering::Relaxed);
    let (sent, flooded) = flood.join().unwrap();
    let dropped = receive_buffer_drops() - drops0;
    let log = &report.log;
    let rate = log.setpoint_rate_hz();
    let spoofed = log.link.routing.spoofed;
    eprintln!(
        "flood: {sent} frames in {flooded:.1?} of a {flown:.1?} flight, {spoofed} refused as \
         spoofed, {dropped} dropped by the kernel; {rate:.1} Hz of setpoints"
    );
    assert_eq!(log.end, FlightEnd::Completed { handed_over: true });
    assert_eq!(sent, FLOOD_FRAMES, "the flight ended before the flood did");
    // Every flood frame was refused as spoofed, or dropped by the kernel
    // before the bridge could read it; none reached the flight.
    assert!(spoofed <= sent, "{spoofed} spoofed of {sent} sent");
    assert!(
        spoofed + dropped >= sent,
        "{spoofed} spoofed + {dropped} dropped by the kernel < {sent} sent"
    );
    assert!(rate >= 19.0, "{rate:.1} Hz of setpoints under the flood");
}
