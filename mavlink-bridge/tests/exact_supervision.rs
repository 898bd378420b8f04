//! Supervision to the millisecond: the host driver of the one flight
//! machine against a scripted autopilot over an in-memory link, on a fake
//! clock that moves only when the link waits. No sockets, no tolerances.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use firmware_core::controller::{Decision, Observation};
use firmware_core::safety::Command;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavResult, MavState, MavType, COMMAND_ACK_DATA,
    HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;
use mavlink_bridge::behaviour::companion::{
    Companion, CompanionConfig, CompanionError, FlightEnd, Output, TargetSource,
};
use mavlink_bridge::behaviour::driver::{Driver, FlightError};
use mavlink_bridge::link::clock::{FakeClock, SharedClock};
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::signing::{signing_timestamp, Signer, SigningKey};
use mavlink_bridge::link::wire::{encode, Deframer, MAX_FRAME_LEN};
use mavlink_bridge::link::{Link, MemoryPeer};
use mavlink_bridge::MavMessage;
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const VEHICLE_AT: &str = "10.0.0.1:14580";
const STRANGER_AT: &str = "10.0.0.2:14580";
/// 2025-12-06, µs since the Unix epoch.
const UNIX_T0: u64 = 1_765_000_000_000_000;

/// What the scripted autopilot does and what it saw.
#[derive(Default)]
struct Script {
    /// Heartbeats stop from this vehicle ms.
    heartbeats_until: Option<u64>,
    /// Positions stop from this vehicle ms.
    positions_until: Option<u64>,
    /// Extra frames: (vehicle ms, from, frame bytes), sent once.
    inject: Vec<(u64, SocketAddr, Vec<u8>)>,
    /// Refuse `DO_SET_MODE`.
    refuse_mode: bool,
    /// Address acks to this system instead of the sender.
    ack_to: Option<u8>,
    /// Sign with this key.
    signer: Option<Signer>,
    /// Commands received.
    commands: Vec<(MavCmd, f32)>,
    /// Every frame received, as it arrived.
    received: Vec<Vec<u8>>,
    armed: bool,
    custom_mode: u32,
}

/// A PX4-like autopilot at 1× on the fake clock: heartbeat at 1 Hz,
/// `LOCAL_POSITION_NED` at 20 Hz, every command acked.
struct ScriptedVehicle {
    clock: Arc<FakeClock>,
    script: Arc<Mutex<Script>>,
    deframer: Deframer,
    queue: VecDeque<(Vec<u8>, SocketAddr)>,
    next_heartbeat_ms: u64,
    next_position_ms: u64,
    sequence: u8,
}

impl ScriptedVehicle {
    fn now_ms(&self) -> u64 {
        self.clock.elapsed().as_millis() as u64
    }

    fn frame(&mut self, message: &MavMessage) -> Vec<u8> {
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut out = [0; MAX_FRAME_LEN];
        let unix = UNIX_T0 + self.clock.elapsed().as_micros() as u64;
        let mut script = self.script.lock().unwrap();
        let n = match &mut script.signer {
            Some(s) => s.encode(header, message, signing_timestamp(unix), &mut out),
            None => encode(header, message, &mut out),
        };
        out[..n].to_vec()
    }

    /// Queues whatever is due at `t`.
    fn emit(&mut self, t: u64) {
        let at: SocketAddr = VEHICLE_AT.parse().unwrap();
        let (hb_until, pos_until, armed, mode) = {
            let s = self.script.lock().unwrap();
            (
                s.heartbeats_until,
                s.positions_until,
                s.armed,
                s.custom_mode,
            )
        };
        if t >= self.next_heartbeat_ms {
            self.next_heartbeat_ms += 1000;
            if hb_until.is_none_or(|u| t < u) {
                let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                if armed {
                    base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                let hb = self.frame(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: mode,
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                    base_mode,
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }));
                self.queue.push_back((hb, at));
            }
        }
        if t >= self.next_position_ms {
            self.next_position_ms += 50;
            if pos_until.is_none_or(|u| t < u) {
                let p = self.frame(&position(t as u32));
                self.queue.push_back((p, at));
            }
        }
        let mut script = self.script.lock().unwrap();
        let due: Vec<_> = script.inject.iter().filter(|i| i.0 <= t).cloned().collect();
        script.inject.retain(|i| i.0 > t);
        for (_, from, bytes) in due {
            self.queue.push_back((bytes, from));
        }
    }
}

fn position(time_boot_ms: u32) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: 10.0,
        y: 20.0,
        z: 0.0,
        ..LOCAL_POSITION_NED_DATA::default()
    })
}

impl MemoryPeer for ScriptedVehicle {
    fn take(&mut self, bytes: &[u8], to: SocketAddr) {
        assert_eq!(to, VEHICLE_AT.parse().unwrap(), "sent to the wrong address");
        self.script.lock().unwrap().received.push(bytes.to_vec());
        let mut frames = Vec::new();
        for &b in bytes {
            let mut r = self.deframer.push(b);
            while let Some(x) = r {
                frames.extend(x.ok());
                r = self.deframer.next();
            }
        }
        for f in frames {
            let MavMessage::COMMAND_LONG(c) = f.message else {
                continue;
            };
            let (result, ack_to) = {
                let mut s = self.script.lock().unwrap();
                s.commands.push((c.command, c.param1));
                let result = match c.command {
                    MavCmd::MAV_CMD_DO_SET_MODE if s.refuse_mode => MavResult::MAV_RESULT_DENIED,
                    MavCmd::MAV_CMD_DO_SET_MODE => {
                        s.custom_mode = (c.param2 as u32) << 16;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                        s.armed = c.param1 == 1.0;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    _ => MavResult::MAV_RESULT_ACCEPTED,
                };
                (result, s.ack_to.unwrap_or(f.header.system_id as u8))
            };
            let ack = self.frame(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: c.command,
                result,
                progress: 0,
                result_param2: 0,
                target_system: ack_to,
                target_component: f.header.component_id,
            }));
            self.queue.push_back((ack, VEHICLE_AT.parse().unwrap()));
        }
    }

    fn give(&mut self, timeout: Duration) -> Option<(Vec<u8>, SocketAddr)> {
        let now = self.now_ms();
        self.emit(now);
        if let Some(d) = self.queue.pop_front() {
            return Some(d);
        }
        let next = self.next_heartbeat_ms.min(self.next_position_ms);
        let wait = Duration::from_millis(next.saturating_sub(now));
        if wait <= timeout {
            self.clock.advance(wait.max(Duration::from_micros(1)));
            self.emit(self.now_ms());
            self.queue.pop_front()
        } else {
            self.clock.advance(timeout.max(Duration::from_micros(1)));
            None
        }
    }
}

fn config() -> CompanionConfig {
    CompanionConfig {
        target_source: TargetSource::LocalNed,
        ..CompanionConfig::default()
    }
}

/// A pilot that always holds (these flights never leave the ground).
fn hold(_: u64, _: &Observation) -> Decision {
    Decision::without_inference(Command::Hold, None, None, 0)
}

/// The bridge's endpoint on a fake clock, linked to a vehicle following
/// `script`; `bridge_signer` signs the bridge.
fn endpoint(
    script: Script,
    bridge_signer: Option<Signer>,
) -> (Endpoint, Arc<Mutex<Script>>, Arc<FakeClock>) {
    let clock = FakeClock::new(UNIX_T0);
    let script = Arc::new(Mutex::new(script));
    let vehicle = ScriptedVehicle {
        clock: clock.clone(),
        script: script.clone(),
        deframer: Deframer::new(),
        queue: VecDeque::new(),
        next_heartbeat_ms: 0,
        next_position_ms: 0,
        sequence: 0,
    };
    let shared: SharedClock = clock.clone();
    let mut endpoint =
        Endpoint::new(Link::memory(Box::new(vehicle), "scripted"), 1, 191).with_clock(shared);
    if let Some(s) = bridge_signer {
        endpoint = endpoint.with_signing(s);
    }
    (endpoint, script, clock)
}

/// The driver on a fake clock with `script`, by `config`.
fn driver_with(
    script: Script,
    bridge_signer: Option<Signer>,
    config: CompanionConfig,
) -> (Driver, Arc<Mutex<Script>>, Arc<FakeClock>) {
    let (endpoint, script, clock) = endpoint(script, bridge_signer);
    (Driver::new(endpoint, config, 10, 10.0, None), script, clock)
}

fn driver(
    script: Script,
    bridge_signer: Option<Signer>,
) -> (Driver, Arc<Mutex<Script>>, Arc<FakeClock>) {
    driver_with(script, bridge_signer, config())
}

/// Turns until the fake clock reads `ms`.
fn run_until(d: &mut Driver, clock: &FakeClock, ms: u64) {
    while clock.elapsed() < Duration::from_millis(ms) {
        d.turn(&mut hold).unwrap();
    }
}

/// Flies until the end: the set-up's error.
fn set_up_error(d: &mut Driver) -> FlightError {
    d.fly_with(&mut hold, None).unwrap_err()
}

#[test]
fn heartbeat_loss_is_declared_3_s_after_the_last_frame_and_not_before() {
    let script = Script {
        // Heartbeats stop at 2 s; positions go on until 10 s.
        heartbeats_until: Some(2_000),
        positions_until: Some(10_000),
        ..Script::default()
    };
    // Long mode confirmations: the set-up waits while the heartbeat is gone.
    let config = CompanionConfig {
        confirm_ms: 60_000,
        ..config()
    };
    let (mut s, _, clock) = driver_with(script, None, config);
    // Positions count as hearing the vehicle: no loss while they come.
    run_until(&mut s, &clock, 9_990);
    assert!(!s.heartbeat_lost());
    // The last position is stamped 9 950 ms: lost once 3 000 ms have passed.
    run_until(&mut s, &clock, 12_940);
    assert!(!s.heartbeat_lost(), "at {:?}", clock.elapsed());
    assert_eq!(s.companion().end(), None);
    run_until(&mut s, &clock, 12_960);
    assert_eq!(
        s.companion().end(),
        Some(FlightEnd::Failed(CompanionError::HeartbeatLost))
    );
}

#[test]
fn one_far_future_timestamp_is_dropped_and_never_reaches_the_position() {
    let mut forged = [0; MAX_FRAME_LEN];
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let n = encode(
        header,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: u32::MAX,
            x: 99.0,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
        &mut forged,
    );
    let script = Script {
        inject: vec![(1_025, VEHICLE_AT.parse().unwrap(), forged[..n].to_vec())],
        ..Script::default()
    };
    let (mut s, _, clock) = driver(script, None);
    run_until(&mut s, &clock, 3_000);
    assert_eq!(s.companion().stats().implausible_stamps, 1);
    let fix = s.companion().position().unwrap();
    assert_eq!(fix.enu, [20.0, 10.0, 0.0]);
    assert!((2_900..=3_000).contains(&fix.time_ms), "{fix:?}");
}

#[test]
fn a_flood_of_acks_for_another_command_changes_nothing() {
    let ack = |i: u32| {
        let mut out = [0; MAX_FRAME_LEN];
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: i as u8,
        };
        let n = encode(
            header,
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_NAV_LAND,
                result: MavResult::MAV_RESULT_ACCEPTED,
                progress: 0,
                result_param2: 0,
                target_system: 1,
                target_component: 191,
            }),
            &mut out,
        );
        out[..n].to_vec()
    };
    let flood: Vec<_> = (0..100_000u32)
        .map(|i| (1_000, VEHICLE_AT.parse().unwrap(), ack(i)))
        .collect();
    let commands = |inject| {
        let (mut s, script, clock) = driver(
            Script {
                inject,
                ..Script::default()
            },
            None,
        );
        run_until(&mut s, &clock, 4_000);
        let c = script.lock().unwrap().commands.clone();
        (c, s.companion().stage())
    };
    let (flooded, stage) = commands(flood);
    let (quiet, quiet_stage) = commands(Vec::new());
    assert_eq!(flooded, quiet);
    assert_eq!(stage, quiet_stage);
    assert!(flooded.len() >= 3, "{flooded:?}");
}

#[test]
fn an_ack_addressed_to_another_system_is_not_ours() {
    let script = Script {
        ack_to: Some(42),
        ..Script::default()
    };
    let (mut s, script, _) = driver(script, None);
    let err = set_up_error(&mut s);
    assert!(
        matches!(
            err,
            FlightError::SetUp {
                error: CompanionError::NoAck(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
                ..
            }
        ),
        "{err}"
    );
    // The failure says what the link saw: the 20 acks came in and were
    // not ours.
    let text = err.to_string();
    let (words, counters) = text.split_once(" [link: ").unwrap();
    assert_eq!(
        words,
        "MAV_CMD_SET_MESSAGE_INTERVAL: no COMMAND_ACK after 20 tries"
    );
    assert!(counters.ends_with(" sent]"), "{text}");
    let decoded: u64 = counters.split(' ').next().unwrap().parse().unwrap();
    assert!(decoded >= 20, "{text}");
    // The router drops them (their target_system is not ours) before
    // telemetry would.
    assert_eq!(s.endpoint().stats().routing.not_for_us, 20);
    assert_eq!(script.lock().unwrap().commands.len(), 20);
}

#[test]
fn frames_claiming_the_vehicle_from_another_address_are_spoofed() {
    let mut out = [0; MAX_FRAME_LEN];
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let n = encode(header, &position(1_000_000), &mut out);
    let fake: Vec<_> = (0..50)
        .map(|i| {
            (
                500 + i * 20,
                STRANGER_AT.parse().unwrap(),
                out[..n].to_vec(),
            )
        })
        .collect();
    let (mut s, _, clock) = driver(
        Script {
            inject: fake,
            ..Script::default()
        },
        None,
    );
    run_until(&mut s, &clock, 2_000);
    assert_eq!(s.endpoint().stats().routing.spoofed, 50);
    assert_eq!(s.companion().stats().implausible_stamps, 0);
    assert!(s.companion().position().unwrap().time_ms < 2_000);
}

#[test]
fn with_the_wrong_key_nothing_is_accepted() {
    let script = Script {
        signer: Some(Signer::new(SigningKey::new([1; 32]), 0)),
        ..Script::default()
    };
    let bridge = Signer::new(SigningKey::new([2; 32]), 0);
    let (mut e, _, clock) = endpoint(script, Some(bridge));
    while clock.elapsed() < Duration::from_secs(3) {
        assert!(e.recv(Duration::from_millis(5)).unwrap().is_none());
    }
    let stats = e.stats();
    // Heartbeats and positions for 3 s, every one refused before its
    // payload was decoded.
    assert!(stats.routing.bad_signature >= 63, "{stats:?}");
    assert_eq!(stats.wire.frames, 0, "{stats:?}");
    assert!(e.routes().is_empty());
}

#[test]
fn a_signing_bridge_facing_an_autopilot_that_does_not_sign_says_why_it_heard_nothing() {
    let (mut s, _, _) = driver(
        Script::default(),
        Some(Signer::new(SigningKey::new([4; 32]), 0)),
    );
    let text = set_up_error(&mut s).to_string();
    // The link's counters close the line: nothing accepted, every frame
    // refused.
    let (e, counters) = text.split_once(" [link: ").unwrap();
    assert!(
        counters.starts_with("0 frames decoded, 0 dropped, ")
            && counters.ends_with(" refused, 0 sent]"),
        "{text}"
    );
    // 10 s of heartbeats and positions, every one refused.
    let refused: u64 = e
        .split("; ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(refused >= 200, "{e}");
    assert!(
        e.starts_with("no PX4 or ArduPilot heartbeat from system 1 component 1 within 10s; ")
            && e.ends_with(" unsigned frames were refused: is signing set up on the autopilot?"),
        "{e}"
    );
    let script = Script {
        signer: Some(Signer::new(SigningKey::new([1; 32]), 0)),
        ..Script::default()
    };
    let (mut s, _, _) = driver(script, Some(Signer::new(SigningKey::new([2; 32]), 0)));
    let e = set_up_error(&mut s).to_string();
    assert!(
        e.contains(
            " frames signed with another key were refused: does the autopilot use the same key? [link: "
        ),
        "{e}"
    );
}

#[test]
fn with_the_right_key_signed_frames_are_accepted_and_unsigned_ones_refused() {
    let key = SigningKey::new([3; 32]);
    let mut unsigned = [0; MAX_FRAME_LEN];
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let n = encode(header, &position(700), &mut unsigned);
    let script = Script {
        signer: Some(Signer::new(key.clone(), 0)),
        inject: vec![(700, VEHICLE_AT.parse().unwrap(), unsigned[..n].to_vec())],
        ..Script::default()
    };
    let (mut s, _, clock) = driver(script, Some(Signer::new(key, 0)));
    run_until(&mut s, &clock, 1_000);
    let stats = s.endpoint().stats();
    assert_eq!(stats.routing.unsigned, 1, "{stats:?}");
    assert_eq!(stats.routing.bad_signature, 0);
    assert!(s.companion().position().is_some());
}

#[test]
fn a_refused_mode_after_arming_disarms_the_vehicle_on_the_ground() {
    let script = Script {
        refuse_mode: true,
        ..Script::default()
    };
    let (mut s, script, _) = driver(script, None);
    let err = set_up_error(&mut s);
    assert!(
        matches!(
            err,
            FlightError::SetUp {
                error: CompanionError::Refused(MavCmd::MAV_CMD_DO_SET_MODE, _),
                ..
            }
        ),
        "{err}"
    );
    let commands = script.lock().unwrap().commands.clone();
    let arms: Vec<f32> = commands
        .iter()
        .filter(|c| c.0 == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
        .map(|c| c.1)
        .collect();
    assert_eq!(arms.first(), Some(&1.0));
    assert_eq!(arms.last(), Some(&0.0), "{commands:?}");
    assert!(!script.lock().unwrap().armed);
}

#[test]
fn the_host_driver_sends_the_machines_frames_byte_for_byte() {
    // A set-up that streams, arms, enters OFFBOARD, never climbs (the
    // script stays on the ground), times out and disarms.
    let config = CompanionConfig {
        takeoff_wait_ms: 5_000,
        ..config()
    };
    let (mut host, host_script, _) = driver_with(Script::default(), None, config);
    let err = set_up_error(&mut host);
    assert!(matches!(
        err,
        FlightError::SetUp {
            error: CompanionError::TakeoffTimeout { .. },
            ..
        }
    ));
    // The machine alone, on the same cadence (a frame, then a poll, waiting
    // no longer than it is due), its frames encoded as the companion image
    // encodes them.
    let (mut endpoint, bare_script, clock) = endpoint(Script::default(), None);
    let ms = || clock.elapsed().as_millis() as u64;
    let mut machine = Companion::new(config, 10, 10.0, 0);
    let mut sequence = 0u8;
    while machine.end().is_none() {
        let now = ms();
        let wait = Duration::from_millis(machine.next_due(now).saturating_sub(now));
        if let Some(f) = endpoint.recv(wait.min(Duration::from_millis(5))).unwrap() {
            machine.on_frame(&f, ms());
        }
        let heard = !endpoint.routes().is_empty();
        machine.poll(ms(), &mut |t, o| (hold(t, o), 0), &mut |o| {
            // Records are the image's extra frames; on UDP nothing goes out
            // before the vehicle is heard.
            let (Output::Send(m), true) = (o, heard) else {
                return;
            };
            let header = MavHeader {
                system_id: 1,
                component_id: 191,
                sequence,
            };
            sequence = sequence.wrapping_add(1);
            let mut out = [0; MAX_FRAME_LEN];
            let n = encode(header, m, &mut out);
            endpoint.send_raw(&out[..n]).unwrap();
        });
    }
    assert_eq!(host.companion().end(), machine.end());
    let host = host_script.lock().unwrap().received.clone();
    let bare = bare_script.lock().unwrap().received.clone();
    assert!(host.len() > 100, "{} frames", host.len());
    assert_eq!(host.len(), bare.len());
    for (i, (h, b)) in host.iter().zip(&bare).enumerate() {
        assert_eq!(h, b, "frame {i}");
    }
}
