//! The UAV's discrete altitude levels (paper, "Problem Formulation": `n_h`
//! equally spaced levels between `h_D^min` and `h_D^max`).
//!
//! Level `k ∈ [0, n_h − 1]` flies at `z_k = h_min + k·(h_max − h_min)/(n_h − 1)`,
//! so level 0 is `h_min` and the top level is `h_max`. The paper writes the
//! spacing as `(h_max − h_min)/n_h`, which cannot put both ends on a level;
//! we use `n_h − 1` intervals.

/// Most altitude levels the controller supports (paper: 5–20, Table 1).
pub const MAX_ALTITUDE_LEVELS: u8 = 32;

/// Fewest levels: one band needs a bottom and a top.
pub const MIN_ALTITUDE_LEVELS: u8 = 2;

/// Highest accepted ceiling, metres.
pub const MAX_ALTITUDE_M: f32 = 1_000.0;

/// Why an altitude band was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AltitudeError {
    /// `h_min` or `h_max` is NaN or infinite.
    NotFinite,
    /// `h_min` is not in `(0, MAX_ALTITUDE_M)`.
    MinOutOfRange,
    /// `h_max` is not in `(h_min, MAX_ALTITUDE_M]`.
    MaxOutOfRange,
    /// `n_h` is not in `[MIN_ALTITUDE_LEVELS, MAX_ALTITUDE_LEVELS]`.
    LevelCountOutOfRange,
}

/// A validated altitude band with `n_h` levels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AltitudeLevels {
    h_min: f32,
    h_max: f32,
    n_h: u8,
}

impl AltitudeLevels {
    /// A checked band: `0 < h_min < h_max ≤ MAX_ALTITUDE_M`, `n_h` in
    /// `[MIN_ALTITUDE_LEVELS, MAX_ALTITUDE_LEVELS]`.
    pub fn new(h_min: f32, h_max: f32, n_h: u8) -> Result<Self, AltitudeError> {
        if !h_min.is_finite() || !h_max.is_finite() {
            return Err(AltitudeError::NotFinite);
        }
        if h_min <= 0.0 || h_min >= MAX_ALTITUDE_M {
            return Err(AltitudeError::MinOutOfRange);
        }
        if h_max <= h_min || h_max > MAX_ALTITUDE_M {
            return Err(AltitudeError::MaxOutOfRange);
        }
        if !(MIN_ALTITUDE_LEVELS..=MAX_ALTITUDE_LEVELS).contains(&n_h) {
            return Err(AltitudeError::LevelCountOutOfRange);
        }
        Ok(Self { h_min, h_max, n_h })
    }

    /// Lowest altitude, metres.
    pub fn h_min(&self) -> f32 {
        self.h_min
    }

    /// Highest altitude, metres.
    pub fn h_max(&self) -> f32 {
        self.h_max
    }

    /// Number of levels `n_h`.
    pub fn count(&self) -> u8 {
        self.n_h
    }

    /// Index of the top level, `n_h − 1`.
    pub fn top(&self) -> u8 {
        self.n_h - 1
    }

    /// Height between adjacent levels (the paper's `h_c`, Table 1).
    pub fn spacing(&self) -> f32 {
        (self.h_max - self.h_min) / f32::from(self.n_h - 1)
    }

    /// `level` clamped into `[0, top]`.
    pub fn clamp(&self, level: u8) -> u8 {
        level.min(self.top())
    }

    /// Altitude of `level` (clamped into the band), metres. The top level
    /// returns exactly `h_max`.
    pub fn height(&self, level: u8) -> f32 {
        let level = self.clamp(level);
        if level == self.top() {
            self.h_max
        } else {
            self.h_min + f32::from(level) * self.spacing()
        }
    }

    /// The level nearest to altitude `z`, clamped into the band; NaN maps to
    /// level 0.
    pub fn nearest_level(&self, z: f32) -> u8 {
        let k = libm::roundf((z - self.h_min) / self.spacing());
        if k >= f32::from(self.top()) {
            self.top()
        } else if k > 0.0 {
            // In (0, top): the cast is exact.
            k as u8
        } else {
            0
        }
    }

    /// One level up, staying at the top.
    pub fn up(&self, level: u8) -> u8 {
        self.clamp(level.saturating_add(1))
    }

    /// One level down, staying at the bottom.
    pub fn down(&self, level: u8) -> u8 {
        self.clamp(level).saturating_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn paper_band_has_its_ends_on_levels() {
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        assert_eq!(levels.height(0), 5.0);
        assert_eq!(levels.height(5), 30.0);
        assert_eq!(levels.spacing(), 5.0);
        assert_eq!(levels.height(200), 30.0);
        assert_eq!(levels.up(5), 5);
        assert_eq!(levels.down(0), 0);
    }

    #[test]
    fn rejects_bad_bands() {
        assert_eq!(
            AltitudeLevels::new(f32::NAN, 10.0, 5),
            Err(AltitudeError::NotFinite)
        );
        assert_eq!(
            AltitudeLevels::new(0.0, 10.0, 5),
            Err(AltitudeError::MinOutOfRange)
        );
        assert_eq!(
            AltitudeLevels::new(10.0, 10.0, 5),
            Err(AltitudeError::MaxOutOfRange)
        );
        assert_eq!(
            AltitudeLevels::new(1.0, 10.0, 1),
            Err(AltitudeError::LevelCountOutOfRange)
        );
        assert_eq!(
            AltitudeLevels::new(1.0, 10.0, MAX_ALTITUDE_LEVELS + 1),
            Err(AltitudeError::LevelCountOutOfRange)
        );
    }

    #[test]
    fn nearest_level_clamps_outside_the_band() {
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        assert_eq!(levels.nearest_level(-100.0), 0);
        assert_eq!(levels.nearest_level(1.0e4), 5);
        assert_eq!(levels.nearest_level(f32::NAN), 0);
        assert_eq!(levels.nearest_level(12.4), 1);
        assert_eq!(levels.nearest_level(12.6), 2);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        #[test]
        fn level_height_round_trip(
            h_min in 0.5f32..50.0,
            span in 1.0f32..200.0,
            n_h in MIN_ALTITUDE_LEVELS..=MAX_ALTITUDE_LEVELS,
            level in 0u8..=255,
        ) {
            let levels = AltitudeLevels::new(h_min, h_min + span, n_h).unwrap();
            let level = levels.clamp(level);
            prop_assert_eq!(levels.nearest_level(levels.height(level)), level);
        }

        #[test]
        fn heights_increase_with_level(
            h_min in 0.5f32..50.0,
            span in 1.0f32..200.0,
            n_h in MIN_ALTITUDE_LEVELS..=MAX_ALTITUDE_LEVELS,
        ) {
            let levels = AltitudeLevels::new(h_min, h_min + span, n_h).unwrap();
            for k in 0..levels.top() {
                prop_assert!(levels.height(k) < levels.height(k + 1));
            }
            prop_assert!(levels.height(levels.top()) <= levels.h_max());
        }
    }
}
