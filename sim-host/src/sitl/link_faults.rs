//! The link-faults report: the same SITL flight through each impairment a
//! real radio link or a hostile network brings (loss, jitter, duplicates,
//! garbage, cuts, a spoofing peer, a peer stealing the port, forged
//! signatures), and the 30 %-loss flight over many relay seeds, each with
//! its outcome next to the clean simulator run.

use crate::sitl::fly::{fly, BridgeOptions, FlightReport, Vehicle};
use crate::sitl::relay::{Cut, Direction, Impairment};
use crate::sitl::vehicle::SitlOptions;
use crate::world::settings::ValidSettings;
use anyhow::Result;
use mavlink::dialects::common::{
    MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink_bridge::behaviour::flight_log::{FlightEnd, Hold};
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::signing::{Signer, SigningKey};
use mavlink_bridge::link::Link;
use mavlink_bridge::MavMessage;
use serde::Serialize;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Vehicle ms after the relay starts at which cuts begin (inside the
/// flight: take-off takes a few seconds).
const CUT_AT_MS: u64 = 20_000;
/// The key of the signed scenarios.
const KEY: [u8; 32] = [0x5A; 32];

/// A hostile peer on the bridge's port.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Peer {
    /// None.
    None,
    /// Sends the vehicle's position (1:1) from another port, once the
    /// vehicle has spoken.
    Spoof,
    /// Speaks first, as autopilot system 99.
    Steal,
    /// Sends the vehicle's position (1:1) signed with the wrong key.
    Forge,
}

/// One row of the table.
struct Scenario {
    name: &'static str,
    impairment: Impairment,
    peer: Peer,
    signed: bool,
}

/// An outcome.
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    /// What was done.
    pub scenario: String,
    /// The relay's seed.
    pub seed: u64,
    /// How the flight ended (or the error that stopped it).
    pub end: String,
    /// Steps flown.
    pub steps: usize,
    /// TIME of the flight, %.
    pub time_pct: f64,
    /// TIME of the same seed in the simulator, %.
    pub direct_time_pct: f64,
    /// Steps of the world that had passed when the bridge took its first
    /// decision (the SITL's world starts when the vehicle holds the start;
    /// the bridge starts once the heartbeat confirms the mode, later on a
    /// lossy link).
    pub start_lag_steps: u64,
    /// Steps held for stale telemetry.
    pub stale_holds: usize,
    /// Setpoints per second of vehicle time.
    pub setpoint_hz: f64,
    /// Frames refused (spoofed, unsigned, bad signature, replayed).
    pub refused: u64,
    /// Frames dropped by the deframer.
    pub dropped: u64,
    /// Frames the hostile peer got back.
    pub peer_received: u64,
}

/// Rows of the table.
pub fn scenario_count() -> u64 {
    scenarios().len() as u64
}

fn scenarios() -> Vec<Scenario> {
    let plain = |name, impairment| Scenario {
        name,
        impairment,
        peer: Peer::None,
        signed: false,
    };
    let loss = |p| Impairment {
        loss: p,
        ..Impairment::default()
    };
    let cut = |for_ms, direction| Impairment {
        cuts: vec![Cut {
            at_ms: CUT_AT_MS,
            for_ms,
            direction,
        }],
        ..Impairment::default()
    };
    vec![
        plain("clean", Impairment::default()),
        plain("loss 10 % both ways", loss(0.1)),
        plain("loss 30 % both ways", loss(0.3)),
        plain(
            "jitter 0–200 ms",
            Impairment {
                jitter_ms: 200,
                ..Impairment::default()
            },
        ),
        plain(
            "duplicates 20 %",
            Impairment {
                duplicate: 0.2,
                ..Impairment::default()
            },
        ),
        plain(
            "garbage datagrams 20 %",
            Impairment {
                garbage: 0.2,
                ..Impairment::default()
            },
        ),
        plain("cut 1 s both ways", cut(1_000, Direction::Both)),
        plain(
            "cut 1.8 s vehicle → bridge",
            cut(1_800, Direction::ToBridge),
        ),
        plain("cut 5 s both ways", cut(5_000, Direction::Both)),
        Scenario {
            name: "spoofing peer as 1:1 on another port",
            impairment: Impairment::default(),
            peer: Peer::Spoof,
            signed: false,
        },
        Scenario {
            name: "peer speaking first as system 99",
            impairment: Impairment::default(),
            peer: Peer::Steal,
            signed: false,
        },
        Scenario {
            name: "signed link, peer forging 1:1 with another key",
            impairment: Impairment::default(),
            peer: Peer::Forge,
            signed: true,
        },
    ]
}

/// Starts `peer` against the bridge at `bridge`: returns its stop flag and
/// its thread (frames it received back).
fn start_peer(peer: Peer, bridge: SocketAddr) -> Option<(Arc<AtomicBool>, JoinHandle<u64>)> {
    if peer == Peer::None {
        return None;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let handle = std::thread::spawn(move || {
        let delay = if peer == Peer::Steal { 0 } else { 500 };
        std::thread::sleep(Duration::from_millis(delay));
        let Ok(link) = Link::open(&format!("udpout:{bridge}")) else {
            return 0;
        };
        let (system, signer) = match peer {
            Peer::Steal => (99, None),
            Peer::Forge => (1, Some(Signer::new(SigningKey::new([0xA5; 32]), 0))),
            _ => (1, None),
        };
        let mut e = Endpoint::new(link, system, 1);
        if let Some(s) = signer {
            e = e.with_signing(s);
        }
        let mut received = 0;
        let mut i = 0u32;
        while !flag.load(Ordering::Relaxed) {
            let message = match peer {
                Peer::Steal => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                    base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
                _ => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: i * 50,
                    x: 40.0,
                    y: 40.0,
                    z: -10.0,
                    ..LOCAL_POSITION_NED_DATA::default()
                }),
            };
            let _ = e.send(&message);
            i += 1;
            let until = Instant::now() + Duration::from_millis(10);
            while let Ok(Some(_)) = e.recv(until.saturating_duration_since(Instant::now())) {
                received += 1;
            }
        }
        received
    });
    Some((stop, handle))
}

fn outcome(name: &str, seed: u64, flown: Result<FlightReport>, peer_received: u64) -> Outcome {
    match flown {
        Ok(r) => {
            let l = r.log.link;
            Outcome {
                scenario: name.into(),
                seed,
                end: match r.log.end {
                    FlightEnd::Completed { .. } => "completed".into(),
                    FlightEnd::Yielded { custom_mode } => {
                        format!("yielded to mode {custom_mode:#x}")
                    }
                    FlightEnd::Disarmed => "disarmed".into(),
                    FlightEnd::HeartbeatLost => "heartbeat lost".into(),
                    FlightEnd::VehicleRebooted => "vehicle rebooted".into(),
                    FlightEnd::Failed(e) => format!("set-up failed: {e:?}"),
                },
                steps: r.log.steps.len().saturating_sub(1),
                time_pct: r.metrics.time_pct,
                direct_time_pct: r.direct.map_or(f64::NAN, |d| d.time_pct),
                start_lag_steps: match (
                    r.log.steps.first(),
                    r.sitl.as_ref().and_then(|s| s.episode_start_ms),
                ) {
                    (Some(first), Some(start)) => first.time_ms.saturating_sub(start) / 1000,
                    _ => 0,
                },
                stale_holds: r
                    .log
                    .steps
                    .iter()
                    .filter(|s| s.hold == Some(Hold::StaleTelemetry))
                    .count(),
                setpoint_hz: r.log.setpoint_rate_hz(),
                refused: l.routing.refused(),
                dropped: l.wire.dropped(),
                peer_received,
            }
        }
        Err(e) => Outcome {
            scenario: name.into(),
            seed,
            end: format!("error: {e:#}"),
            steps: 0,
            time_pct: f64::NAN,
            direct_time_pct: f64::NAN,
            start_lag_steps: 0,
            stale_holds: 0,
            setpoint_hz: 0.0,
            refused: 0,
            dropped: 0,
            peer_received,
        },
    }
}

fn fly_scenario(
    settings: &ValidSettings,
    model: &'static [u8],
    scenario: &Scenario,
    speedup: f64,
    seed: u64,
) -> Result<Outcome> {
    let options = SitlOptions {
        speedup,
        ..SitlOptions::default()
    };
    let vehicle = Vehicle::sitl_through_relay(options, scenario.impairment.clone(), seed)?;
    let bridge_address = match &vehicle {
        Vehicle::Sitl { bridge_link, .. } => bridge_link.local_udp_address(),
        Vehicle::Autopilot(_) => None,
    };
    let peer = bridge_address.and_then(|a| start_peer(scenario.peer, a));
    let bridge = BridgeOptions {
        signing_key: scenario.signed.then(|| SigningKey::new(KEY)),
        ..BridgeOptions::default()
    };
    let flown = fly(settings, model, 7, 0, vehicle, &bridge);
    let peer_received = match peer {
        Some((stop, handle)) => {
            stop.store(true, Ordering::Relaxed);
            handle.join().unwrap_or(0)
        }
        None => 0,
    };
    Ok(outcome(scenario.name, seed, flown, peer_received))
}

/// The whole report: every scenario once (relay seed 1), then `seeds`
/// flights at 30 % loss; `progress` hears each outcome.
pub fn run(
    settings: &ValidSettings,
    model: &'static [u8],
    speedup: f64,
    seeds: u64,
    mut progress: impl FnMut(&Outcome),
) -> Result<(Vec<Outcome>, Vec<Outcome>)> {
    let mut table = Vec::new();
    for s in scenarios() {
        let o = fly_scenario(settings, model, &s, speedup, 1)?;
        progress(&o);
        table.push(o);
    }
    let lossy = Scenario {
        name: "loss 30 % both ways",
        impairment: Impairment {
            loss: 0.3,
            ..Impairment::default()
        },
        peer: Peer::None,
        signed: false,
    };
    let mut sweep = Vec::new();
    for seed in 0..seeds {
        let o = fly_scenario(settings, model, &lossy, speedup, 100 + seed)?;
        progress(&o);
        sweep.push(o);
    }
    Ok((table, sweep))
}

/// The markdown table of `table` and the sweep's summary line.
pub fn markdown(table: &[Outcome], sweep: &[Outcome], steps: u32, speedup: f64) -> String {
    let mut md = format!(
        "SITL flight (PX4 flavour, seed 7, {steps} steps, {speedup}x) through the impairment relay; \
         TIME of the flight next to the same seed in the simulator.\n\n\
         | link | outcome | TIME % (simulator) | start lag, steps | stale holds | setpoints Hz | refused | dropped | frames to the peer |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for o in table {
        md.push_str(&format!(
            "| {} | {} | {:.1} ({:.1}) | {} | {} | {:.1} | {} | {} | {} |\n",
            o.scenario,
            o.end,
            o.time_pct,
            o.direct_time_pct,
            o.start_lag_steps,
            o.stale_holds,
            o.setpoint_hz,
            o.refused,
            o.dropped,
            o.peer_received
        ));
    }
    if !sweep.is_empty() {
        let completed = sweep.iter().filter(|o| o.end == "completed").count();
        let failed: Vec<String> = sweep
            .iter()
            .filter(|o| o.end != "completed")
            .map(|o| format!("seed {}: {}", o.seed, o.end))
            .collect();
        md.push_str(&format!(
            "\n30 % loss both ways over {} relay seeds: **{completed} of {} completed**{}.\n",
            sweep.len(),
            sweep.len(),
            if failed.is_empty() {
                String::new()
            } else {
                format!(" ({})", failed.join("; "))
            }
        ));
    }
    md
}
