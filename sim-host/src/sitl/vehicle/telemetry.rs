//! What the vehicle sends: heartbeats, telemetry streams, noise, on every link.

use super::*;
use mavlink::dialects::common::{
    GpsFixType, MavAutopilot, MavModeFlag, MavState, MavType, GLOBAL_POSITION_INT_DATA,
    GPS_GLOBAL_ORIGIN_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;
use mavlink_bridge::protocol::autopilot::Flavour;
use mavlink_bridge::protocol::frame::ned_from_enu;
use mavlink_bridge::protocol::geodesy::GeoPoint;
use mavlink_bridge::protocol::target::TargetSource;
use mavlink_bridge::MavMessage;
use std::io;

impl Sitl {
    /// Sends on every link. A vehicle does not stop because a peer went
    /// away (a closed socket, an unplugged cable): failures are counted.
    pub(super) fn broadcast(&mut self, system: u8, message: &MavMessage) {
        for link in &mut self.links {
            if link.send_as(system, 1, message).is_err() {
                self.report.send_errors += 1;
            }
        }
    }

    pub(super) fn since_episode(&self, after: Option<u64>) -> bool {
        match (after, self.report.episode_start_ms) {
            (Some(after), Some(s)) => self.t_ms >= s + after,
            _ => false,
        }
    }

    pub(super) fn telemetry(&mut self) -> io::Result<()> {
        let t = self.t_ms;
        if self.since_episode(self.options.silent_after_ms) {
            return Ok(());
        }
        if t % 1000 < self.options.tick_ms {
            self.heartbeats();
            let gps = self.gps_raw();
            self.broadcast(self.options.vehicle_system, &gps);
        }
        if self.ekf_ready() && !self.ekf_announced && self.stream_every_ms.is_some() {
            // ArduPilot announces its origin once the EKF has one.
            self.ekf_announced = true;
            let origin = self.origin_message();
            self.broadcast(self.options.vehicle_system, &origin);
        }
        let in_gap = match (self.options.telemetry_gap_ms, self.report.episode_start_ms) {
            (Some((from, to)), Some(s)) => (s + from..s + to).contains(&t),
            _ => false,
        };
        let every = self.stream_every_ms;
        if let Some(every) = every {
            if t.is_multiple_of(every) && !in_gap && self.ekf_ready() {
                let uav = local_position(t, self.position);
                self.broadcast(self.options.vehicle_system, &uav);
            }
        }
        let target_every = every.unwrap_or(50);
        if t.is_multiple_of(target_every)
            && !self.since_episode(self.options.target_silent_after_ms)
        {
            let target = self.env.target_position().horizontal();
            let [dx, dy] = match (self.options.target_away_ms, self.report.episode_start_ms) {
                (Some((from, to, away)), Some(s)) if (s + from..s + to).contains(&t) => away,
                _ => [0.0; 2],
            };
            let message = self.target_message(t, [target.x + dx, target.y + dy, 0.0]);
            self.broadcast(self.options.target_system, &message);
        }
        if let Some(every) = self.options.noise_every_ms {
            if t.is_multiple_of(every) {
                self.send_noise();
            }
        }
        Ok(())
    }

    pub(super) fn heartbeats(&mut self) {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let autopilot = match self.options.flavour {
            Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Flavour::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        };
        let vehicle = heartbeat(
            MavType::MAV_TYPE_QUADROTOR,
            autopilot,
            base_mode,
            self.custom_mode,
        );
        self.broadcast(self.options.vehicle_system, &vehicle);
        let rover = heartbeat(
            MavType::MAV_TYPE_GROUND_ROVER,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            MavModeFlag::empty(),
            0,
        );
        self.broadcast(self.options.target_system, &rover);
    }

    pub(super) fn geo(&self, enu: [f32; 3]) -> GeoPoint {
        self.plane.map_or(self.options.origin, |p| p.geo_of(enu))
    }

    pub(super) fn gps_raw(&self) -> MavMessage {
        let fix = if self.ekf_ready() {
            GpsFixType::GPS_FIX_TYPE_3D_FIX
        } else {
            GpsFixType::GPS_FIX_TYPE_NO_FIX
        };
        let g = self.geo(self.position);
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: self.t_ms * 1000,
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1000.0).round() as i32,
            fix_type: fix,
            satellites_visible: if self.ekf_ready() { 12 } else { 3 },
            ..GPS_RAW_INT_DATA::default()
        })
    }

    pub(super) fn origin_message(&self) -> MavMessage {
        let o = self.options.origin;
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: (o.lat_deg * 1e7).round() as i32,
            longitude: (o.lon_deg * 1e7).round() as i32,
            altitude: (o.alt_m * 1000.0).round() as i32,
            ..GPS_GLOBAL_ORIGIN_DATA::default()
        })
    }

    pub(super) fn home_message(&self) -> MavMessage {
        let g = self.geo(self.home);
        let [x, y, z] = ned_from_enu(self.home);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: (g.lat_deg * 1e7).round() as i32,
            longitude: (g.lon_deg * 1e7).round() as i32,
            altitude: (g.alt_m * 1000.0).round() as i32,
            x,
            y,
            z,
            q: [1.0, 0.0, 0.0, 0.0],
            ..HOME_POSITION_DATA::default()
        })
    }

    pub(super) fn target_message(&self, t: u64, enu: [f32; 3]) -> MavMessage {
        match self.options.target_frame {
            TargetSource::LocalNed => local_position(t, enu),
            TargetSource::Global => {
                let g = self.geo(enu);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t as u32,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (g.alt_m * 1000.0).round() as i32,
                    relative_alt: 0,
                    vx: 0,
                    vy: 0,
                    vz: 0,
                    hdg: u16::MAX,
                })
            }
        }
    }

    pub(super) fn send_noise(&mut self) {
        let Some(link) = self.links.first_mut() else {
            return;
        };
        // Bytes that are no frame, a frame whose payload is corrupted, and a
        // frame cut short.
        let _ = link.send_raw(&[0x00, 0x13, 0x37, 0xFD, 0x09]);
        let mut frame = [0u8; mavlink_bridge::link::wire::MAX_FRAME_LEN];
        let message = heartbeat(
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_PX4,
            MavModeFlag::empty(),
            0,
        );
        let header = MavHeader {
            system_id: u32::from(self.options.vehicle_system),
            component_id: 1,
            sequence: 0,
        };
        let n = mavlink_bridge::link::wire::encode(header, &message, &mut frame);
        if let Some(b) = frame.get_mut(12) {
            *b ^= 0x40;
        }
        let _ = link.send_raw(frame.get(..n).unwrap_or_default());
    }
}

pub(super) fn heartbeat(
    mavtype: MavType,
    autopilot: MavAutopilot,
    base_mode: MavModeFlag,
    custom_mode: u32,
) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype,
        autopilot,
        base_mode,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

pub(super) fn local_position(time_ms: u64, enu: [f32; 3]) -> MavMessage {
    let [x, y, z] = ned_from_enu(enu);
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: time_ms as u32,
        x,
        y,
        z,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
    })
}
