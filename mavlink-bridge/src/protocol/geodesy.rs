//! Geodetic positions (what `GLOBAL_POSITION_INT` and `FOLLOW_TARGET`
//! carry) into the vehicle's local frame (what the controller works in).
//!
//! The local frame is the tangent plane at the vehicle's origin
//! (`GPS_GLOBAL_ORIGIN`, or `HOME_POSITION` with its local position): WGS-84
//! geodetic → Earth-centred Earth-fixed → east/north/up by the rotation at
//! the origin. `nalgebra` holds the vectors and the rotation; the
//! trigonometry is `libm`'s, so host and target compute the same bits.
//! PX4 (azimuthal equidistant on a sphere) and ArduPilot (flat Earth scaled
//! by cos latitude, on a sphere) project slightly differently: their spheres
//! put a degree of latitude up to 0.7 % off the ellipsoid's (0.7 m at 100 m
//! north of the origin, near the equator; 0.1 % at 60°). For a controller
//! that steps 5 m at a time and gates the report by its own field of view,
//! that is below the target's own GPS error.

use nalgebra::{Matrix3, Vector3};

/// WGS-84 semi-major axis, m.
const WGS84_A: f64 = 6_378_137.0;
/// WGS-84 first eccentricity squared.
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// A geodetic position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoPoint {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude, metres (the caller's datum: MAVLink's are above mean sea
    /// level; the local frame only needs differences).
    pub alt_m: f64,
}

impl GeoPoint {
    /// From MAVLink's integers: degrees × 10⁷ and millimetres.
    pub fn from_mavlink(lat_e7: i32, lon_e7: i32, alt_mm: i32) -> Self {
        Self {
            lat_deg: f64::from(lat_e7) * 1e-7,
            lon_deg: f64::from(lon_e7) * 1e-7,
            alt_m: f64::from(alt_mm) * 1e-3,
        }
    }

    fn is_valid(&self) -> bool {
        self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && (-90.0..=90.0).contains(&self.lat_deg)
            && (-180.0..=180.0).contains(&self.lon_deg)
    }

    fn ecef(&self) -> Vector3<f64> {
        let (lat, lon) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        let (sin_lat, cos_lat) = (libm::sin(lat), libm::cos(lat));
        let n = WGS84_A / libm::sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat);
        Vector3::new(
            (n + self.alt_m) * cos_lat * libm::cos(lon),
            (n + self.alt_m) * cos_lat * libm::sin(lon),
            (n * (1.0 - WGS84_E2) + self.alt_m) * sin_lat,
        )
    }
}

/// The vehicle's local frame as a tangent plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalTangentPlane {
    reference_ecef: Vector3<f64>,
    /// ECEF → ENU at the reference.
    rotation: Matrix3<f64>,
    /// The reference's own local position (ENU), so that the frame's origin
    /// may lie elsewhere (a home position away from the EKF origin).
    reference_enu: Vector3<f64>,
}

impl LocalTangentPlane {
    /// The frame in which `reference` has local position `reference_enu`
    /// (`[0; 3]` when it is the origin itself); `None` for an invalid point.
    pub fn through(reference: GeoPoint, reference_enu: [f32; 3]) -> Option<Self> {
        if !reference.is_valid() || !reference_enu.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (lat, lon) = (
            reference.lat_deg.to_radians(),
            reference.lon_deg.to_radians(),
        );
        let (sl, cl, so, co) = (
            libm::sin(lat),
            libm::cos(lat),
            libm::sin(lon),
            libm::cos(lon),
        );
        #[rustfmt::skip]
        let rotation = Matrix3::new(
            -so,       co,      0.0,
            -sl * co, -sl * so, cl,
            cl * co,   cl * so, sl,
        );
        let [e, n, u] = reference_enu;
        Some(Self {
            reference_ecef: reference.ecef(),
            rotation,
            reference_enu: Vector3::new(f64::from(e), f64::from(n), f64::from(u)),
        })
    }

    /// The geodetic position of local point `enu` (the inverse of
    /// [`LocalTangentPlane::enu_of`]; simulators publish their target with it).
    pub fn geo_of(&self, enu: [f32; 3]) -> GeoPoint {
        let [e, n, u] = enu.map(f64::from);
        let ecef = self.reference_ecef
            + self.rotation.transpose() * (Vector3::new(e, n, u) - self.reference_enu);
        // Bowring-free fixed point on the latitude: converges to below a
        // micrometre in a few passes at any height a vehicle flies.
        let p = libm::sqrt(ecef.x * ecef.x + ecef.y * ecef.y);
        let lon = libm::atan2(ecef.y, ecef.x);
        let mut lat = libm::atan2(ecef.z, p * (1.0 - WGS84_E2));
        let mut alt = 0.0;
        for _ in 0..6 {
            let sin_lat = libm::sin(lat);
            let n = WGS84_A / libm::sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat);
            alt = p / libm::cos(lat) - n;
            lat = libm::atan2(ecef.z, p * (1.0 - WGS84_E2 * n / (n + alt)));
        }
        GeoPoint {
            lat_deg: lat.to_degrees(),
            lon_deg: lon.to_degrees(),
            alt_m: alt,
        }
    }

    /// `point` in the local frame, ENU metres; `None` for an invalid point.
    pub fn enu_of(&self, point: GeoPoint) -> Option<[f32; 3]> {
        if !point.is_valid() {
            return None;
        }
        let enu = self.rotation * (point.ecef() - self.reference_ecef) + self.reference_enu;
        Some([enu.x as f32, enu.y as f32, enu.z as f32])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const ZURICH: GeoPoint = GeoPoint {
        lat_deg: 47.397_742,
        lon_deg: 8.545_594,
        alt_m: 488.0,
    };

    #[test]
    fn the_origin_is_zero_and_north_is_north() {
        let plane = LocalTangentPlane::through(ZURICH, [0.0; 3]).unwrap();
        let at = plane.enu_of(ZURICH).unwrap();
        assert!(at.iter().all(|v| v.abs() < 1e-6), "{at:?}");
        // 0.001° of latitude is 111.2 m at 47° N; of longitude, 75.4 m.
        let north = plane
            .enu_of(GeoPoint {
                lat_deg: ZURICH.lat_deg + 0.001,
                ..ZURICH
            })
            .unwrap();
        assert!(
            north[0].abs() < 0.01 && (north[1] - 111.2).abs() < 0.2,
            "{north:?}"
        );
        let east = plane
            .enu_of(GeoPoint {
                lon_deg: ZURICH.lon_deg + 0.001,
                ..ZURICH
            })
            .unwrap();
        assert!(
            (east[0] - 75.4).abs() < 0.2 && east[1].abs() < 0.01,
            "{east:?}"
        );
        let up = plane
            .enu_of(GeoPoint {
                alt_m: ZURICH.alt_m + 10.0,
                ..ZURICH
            })
            .unwrap();
        assert!((up[2] - 10.0).abs() < 1e-3, "{up:?}");
    }

    #[test]
    fn a_reference_away_from_the_origin_shifts_the_frame() {
        let plane = LocalTangentPlane::through(ZURICH, [5.0, -3.0, 0.0]).unwrap();
        assert_eq!(plane.enu_of(ZURICH).unwrap(), [5.0, -3.0, 0.0]);
    }

    #[test]
    fn invalid_points_give_nothing() {
        let bad = GeoPoint {
            lat_deg: 91.0,
            ..ZURICH
        };
        assert!(LocalTangentPlane::through(bad, [0.0; 3]).is_none());
        let plane = LocalTangentPlane::through(ZURICH, [0.0; 3]).unwrap();
        assert!(plane
            .enu_of(GeoPoint {
                lon_deg: f64::NAN,
                ..ZURICH
            })
            .is_none());
    }

    proptest! {
        /// Local → geodetic → local comes back to within a millimetre.
        #[test]
        fn geo_of_inverts_enu_of(
            lat in -80.0f64..80.0, lon in -179.0f64..179.0,
            e in -2000.0f32..2000.0, n in -2000.0f32..2000.0, u in -10.0f32..200.0,
        ) {
            let origin = GeoPoint { lat_deg: lat, lon_deg: lon, alt_m: 400.0 };
            let plane = LocalTangentPlane::through(origin, [0.0; 3]).unwrap();
            let back = plane.enu_of(plane.geo_of([e, n, u])).unwrap();
            for (b, x) in back.iter().zip([e, n, u]) {
                prop_assert!((b - x).abs() < 1e-3, "{back:?} vs {:?}", [e, n, u]);
            }
        }

        /// Within a kilometre, the tangent plane agrees with ArduPilot's
        /// flat-Earth offsets to 1 % of the distance (the sphere against
        /// the ellipsoid).
        #[test]
        fn small_offsets_agree_with_a_flat_earth(
            lat in -60.0f64..60.0, lon in -179.0f64..179.0,
            dn in -1000.0f64..1000.0, de in -1000.0f64..1000.0,
        ) {
            let origin = GeoPoint { lat_deg: lat, lon_deg: lon, alt_m: 100.0 };
            // ArduPilot's LATLON_TO_M, metres per degree on its sphere.
            let m_per_deg = 111_319.5;
            let p = GeoPoint {
                lat_deg: lat + dn / m_per_deg,
                lon_deg: lon + de / (m_per_deg * lat.to_radians().cos()),
                alt_m: 100.0,
            };
            let enu = LocalTangentPlane::through(origin, [0.0; 3]).unwrap().enu_of(p).unwrap();
            let d = (dn * dn + de * de).sqrt().max(1.0);
            let err = ((f64::from(enu[0]) - de).powi(2) + (f64::from(enu[1]) - dn).powi(2)).sqrt();
            prop_assert!(err <= 0.01 * d, "{enu:?} vs e {de} n {dn}: {err} m");
        }
    }
}
