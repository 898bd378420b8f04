//! `fly --pil`: the Cortex-M4 companion image flies the SITL vehicle, and
//! a host bridge flight of the same seed beside it.

use super::fly::{bridge_options, FlavourArg, FlyArgs, Staging};
use super::*;
use anyhow::{anyhow, Result};
use mavlink_bridge::protocol::autopilot::Flavour;
use serde::Serialize;
use sim_host::eval::metrics::EpisodeMetrics;
use sim_host::output::write_text;
use sim_host::sitl::companion::{
    compare_with_flight, fly_companion, CompanionReport, FlightComparison, Replay, Side,
};
use sim_host::sitl::fly::{fly, Vehicle};
use sim_host::sitl::pil::{DeviceFigures, PilOptions};
use sim_host::sitl::vehicle::SitlOptions;
use std::path::Path;

/// The host flight's speed-up: a quarter of the default `fly`'s, so that a
/// loaded machine still decides every step on time.
const HOST_SPEEDUP: f64 = 5.0;

/// What `pil.json` holds.
#[derive(Serialize)]
pub(crate) struct PilRecord {
    seed: u64,
    episode: u64,
    steps: u32,
    flavour: String,
    end: String,
    /// Boundaries the image reported (steps + 1).
    boundaries: usize,
    /// Setpoints the image sent between the first boundary and the last,
    /// and their rate in vehicle time.
    setpoints: u32,
    setpoint_rate_hz: f64,
    /// Every decision fed back to the host controller: identical words.
    replay: ReplaySummary,
    /// Against the host bridge's flight of the same seed.
    versus_host_flight: FlightComparison,
    device: DeviceFigures,
    pil: EpisodeMetrics,
    host_flight: EpisodeMetrics,
    simulator: EpisodeMetrics,
    wall_seconds: f64,
}

#[derive(Serialize)]
struct ReplaySummary {
    compared: usize,
    identical: usize,
}

impl From<&Replay> for ReplaySummary {
    fn from(r: &Replay) -> Self {
        Self {
            compared: r.compared,
            identical: r.identical,
        }
    }
}

pub(crate) fn fly_pil(
    s: &Setting,
    link: &FlyArgs,
    model: &Path,
    model_key: Option<&Path>,
    seed: u64,
    episode: u64,
    out: &Path,
) -> Result<()> {
    // The model the image links, checked as the image will check it.
    let bytes = super::fly::checked_model(model, model_key, s)?;
    let root = std::env::current_dir()?;
    let absolute = |p: &Path| {
        std::path::absolute(p).with_context(|| format!("cannot resolve {}", p.display()))
    };
    let flavour = match link.flavour {
        FlavourArg::Px4 => Flavour::Px4,
        FlavourArg::Ardupilot => Flavour::ArduPilot,
    };
    let staging = Staging::new(out)?;
    let steps = s.settings.raw().episode.max_steps;
    eprintln!(
        "host bridge flight: {steps} steps at {HOST_SPEEDUP}x (seed {seed}, episode {episode})"
    );
    let host_vehicle = Vehicle::sitl_over_udp(SitlOptions {
        speedup: HOST_SPEEDUP,
        flavour,
        ..SitlOptions::default()
    })?;
    let bridge = bridge_options(link)?;
    let host = fly(&s.settings, bytes, seed, episode, host_vehicle, &bridge)?;
    eprintln!(
        "processor in the loop: building the companion image and flying {steps} steps in real time (~{:.0} min)",
        f64::from(steps) / 60.0 + 0.2
    );
    let side = Side::Pil(PilOptions {
        root,
        build: true,
        tlog: (!link.no_tlog).then(|| {
            link.tlog
                .clone()
                .unwrap_or_else(|| staging.path("flight.tlog"))
        }),
        signing_key: bridge.signing_key.clone(),
        model: Some(absolute(model)?),
        model_key: model_key.map(absolute).transpose()?,
    });
    let options = SitlOptions {
        speedup: 1.0,
        flavour,
        ..SitlOptions::default()
    };
    let bar = ProgressBar::new(u64::from(steps) + 1);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} boundaries reported by the M4",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let flown = fly_companion(
        &s.settings,
        bytes,
        seed,
        episode,
        options,
        &side,
        &mut |n| bar.set_position(n as u64),
    );
    bar.finish_and_clear();
    let report = match flown {
        Ok(r) => r,
        Err(e) => {
            staging.abandon(Some("flight.tlog"));
            return Err(e);
        }
    };
    let record = pil_record(&report, &host, seed, episode, steps, flavour)?;
    let md = pil_markdown(&record);
    println!("{md}");
    write_text(&staging.path("pil.md"), &md)?;
    write_text(
        &staging.path("pil.json"),
        &serde_json::to_string_pretty(&record)?,
    )?;
    let m = &report.metrics;
    let title = format!(
        "PIL flight, the Cortex-M4 image over its USART: n = {}, wind {}, seed {seed} (TIME {:.0}%, DIS {:.1} m)",
        s.obstacles, s.wind, m.time_pct, m.dis
    );
    staging.finish_flight(&report.trajectory, &s.settings, title)
}

fn pil_record(
    report: &CompanionReport,
    host: &sim_host::sitl::fly::FlightReport,
    seed: u64,
    episode: u64,
    steps: u32,
    flavour: Flavour,
) -> Result<PilRecord> {
    let device = report
        .device
        .clone()
        .ok_or_else(|| anyhow!("the PIL flight has no device figures"))?;
    let vehicle_ms = report
        .run
        .records
        .last()
        .zip(report.run.records.first())
        .map_or(0, |(l, f)| l.time_ms.saturating_sub(f.time_ms));
    Ok(PilRecord {
        seed,
        episode,
        steps,
        flavour: format!("{flavour:?}"),
        end: format!("{:?}", report.run.end),
        boundaries: report.run.records.len(),
        setpoints: report.run.flight_setpoints,
        setpoint_rate_hz: f64::from(report.run.flight_setpoints) * 1000.0
            / f64::from(vehicle_ms.max(1)),
        replay: (&report.replay).into(),
        versus_host_flight: compare_with_flight(&report.run.records, &host.log.steps),
        device,
        pil: report.metrics,
        host_flight: host.metrics,
        simulator: report.direct,
        wall_seconds: report.trajectory.wall_seconds,
    })
}

/// The PIL flight's tables.
pub(crate) fn pil_markdown(r: &PilRecord) -> String {
    let mut md = format!(
        "Seed {}, episode {}, {} steps, the SITL vehicle ({}) in real time; the shipped int8 model in the \
         Cortex-M4 companion image (QEMU `netduinoplus2`, USART1 on a TCP chardev).\n\n\
         | run | TIME % | DIS m (3-D) | REW | collisions | RMSE m (horizontal) |\n|---|---|---|---|---|---|\n",
        r.seed, r.episode, r.steps, r.flavour
    );
    for (name, m) in [
        ("PIL: the M4 image over its USART", &r.pil),
        ("host bridge over UDP, same seed", &r.host_flight),
        ("simulator, same seed", &r.simulator),
    ] {
        md.push_str(&format!(
            "| {name} | {:.1} | {:.2} | {:.2} | {} | {:.2} |\n",
            m.time_pct, m.dis, m.rew, m.collisions, m.rmse
        ));
    }
    let d = &r.device;
    let v = &r.versus_host_flight;
    md.push_str(&format!(
        "\n| figure | value |\n|---|---|\n\
         | decisions replayed on the host, identical (all words) | {} of {} |\n\
         | decisions equal to the host flight's (command / Q bits) | {} / {} of {} ({} boundaries the host held, not compared) |\n\
         | setpoints sent, rate (vehicle time) | {} at {:.1} Hz |\n\
         | instructions per decision on the M4 (mean / max) | {:.0} / {} |\n\
         | instructions per setpoint cycle besides decisions | {:.0} |\n\
         | frames decoded / not read (outside its subset) / dropped by the image, bytes overrun | {} / {} / {} / {} |\n\
         | companion image flash / RAM (static + peak stack) | {} B / {} B ({} + {}) |\n\
         | end | {} |\n",
        r.replay.identical,
        r.replay.compared,
        v.same_command,
        v.same_q_bits,
        v.compared,
        v.host_held,
        r.setpoints,
        r.setpoint_rate_hz,
        d.instructions_per_decision,
        d.max_instructions_per_decision,
        d.instructions_per_setpoint_cycle,
        d.frames,
        d.frames_not_read,
        d.frames_dropped,
        d.rx_dropped,
        d.flash_bytes,
        d.static_ram_bytes + d.stack_peak_bytes,
        d.static_ram_bytes,
        d.stack_peak_bytes,
        r.end,
    ));
    if let Some(f) = &v.first_difference {
        md.push_str(&format!(
            "\nThe flights part at step {}: the M4 saw the UAV at {:?}, the host bridge at {:?} ({}).\n",
            f.step,
            f.companion_uav,
            f.host_uav,
            if f.same_observation {
                "the same observation: a defect"
            } else {
                "different observations: timing, the vehicle reached its setpoints at different moments"
            }
        ));
    }
    md
}
