//! ENU ↔ NED: firmware-core works in ENU metres (x east, y north, z up);
//! MAVLink's `LOCAL_NED` frame is x north, y east, z down. This module is the
//! only place the axes are swapped.

/// An ENU position `[east, north, up]` as NED `[north, east, down]`.
pub fn ned_from_enu([east, north, up]: [f32; 3]) -> [f32; 3] {
    [north, east, -up]
}

/// A NED position `[north, east, down]` as ENU `[east, north, up]`.
pub fn enu_from_ned([north, east, down]: [f32; 3]) -> [f32; 3] {
    [east, north, -down]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn axes_go_where_they_should() {
        // 10 m east, 20 m north, 30 m up.
        assert_eq!(ned_from_enu([10.0, 20.0, 30.0]), [20.0, 10.0, -30.0]);
        assert_eq!(enu_from_ned([20.0, 10.0, -30.0]), [10.0, 20.0, 30.0]);
    }

    proptest! {
        #[test]
        fn round_trip_is_exact(e in -1e4f32..1e4, n in -1e4f32..1e4, u in -1e4f32..1e4) {
            prop_assert_eq!(enu_from_ned(ned_from_enu([e, n, u])), [e, n, u]);
        }
    }
}
