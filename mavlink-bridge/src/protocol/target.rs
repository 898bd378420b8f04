//! The target's reports: which of its messages carry its position, and
//! that position in the vehicle's local frame. Shared by the host's
//! telemetry and the companion, so both read a report the same way.

use crate::protocol::frame::enu_from_ned;
use crate::protocol::geodesy::{GeoPoint, LocalTangentPlane};
use crate::MavMessage;

/// Where the target's position comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetSource {
    /// `GLOBAL_POSITION_INT` or `FOLLOW_TARGET` from the target's system,
    /// placed in the vehicle's local frame by its `GPS_GLOBAL_ORIGIN` (or
    /// `HOME_POSITION`): what a phone, a GCS follow-me or a rover sends.
    Global,
    /// `LOCAL_POSITION_NED` from the target's system, in the vehicle's own
    /// local frame (simulators that share one origin).
    LocalNed,
}

/// What one message from the target's system says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TargetReport {
    /// The target is here (ENU, m; every coordinate finite).
    At([f32; 3]),
    /// A geodetic report before the vehicle's origin is known.
    WithoutOrigin,
    /// Not a position report of this source, or not a finite one.
    Ignored,
}

/// Reads `message` (from the target's system) as `source` describes it.
pub fn read_report(
    source: TargetSource,
    message: &MavMessage,
    origin: Option<&LocalTangentPlane>,
) -> TargetReport {
    let geodetic = match (source, message) {
        (TargetSource::LocalNed, MavMessage::LOCAL_POSITION_NED(p)) => {
            return finite(enu_from_ned([p.x, p.y, p.z]));
        }
        (TargetSource::Global, MavMessage::GLOBAL_POSITION_INT(g)) => {
            GeoPoint::from_mavlink(g.lat, g.lon, g.alt)
        }
        // FOLLOW_TARGET's altitude is metres AMSL (a float).
        (TargetSource::Global, MavMessage::FOLLOW_TARGET(f)) => GeoPoint {
            lat_deg: f64::from(f.lat) * 1e-7,
            lon_deg: f64::from(f.lon) * 1e-7,
            alt_m: f64::from(f.alt),
        },
        _ => return TargetReport::Ignored,
    };
    match origin.map(|o| o.enu_of(geodetic)) {
        None => TargetReport::WithoutOrigin,
        Some(Some(enu)) => finite(enu),
        Some(None) => TargetReport::Ignored,
    }
}

fn finite(enu: [f32; 3]) -> TargetReport {
    if enu.iter().all(|v| v.is_finite()) {
        TargetReport::At(enu)
    } else {
        TargetReport::Ignored
    }
}

/// Takes the vehicle's origin from `message` (a message of the vehicle's):
/// `GPS_GLOBAL_ORIGIN` always, `HOME_POSITION` (whose local position says
/// where the origin is) while no origin is known.
pub fn update_origin(origin: &mut Option<LocalTangentPlane>, message: &MavMessage) {
    match message {
        MavMessage::GPS_GLOBAL_ORIGIN(o) => {
            let point = GeoPoint::from_mavlink(o.latitude, o.longitude, o.altitude);
            *origin = LocalTangentPlane::through(point, [0.0; 3]);
        }
        MavMessage::HOME_POSITION(h) if origin.is_none() => {
            let home = GeoPoint::from_mavlink(h.latitude, h.longitude, h.altitude);
            *origin = LocalTangentPlane::through(home, enu_from_ned([h.x, h.y, h.z]));
        }
        _ => {}
    }
}
