//! The camera's target detector: what it reports each step, as a real one
//! would, from the truth Algorithm 1 judges by. A target in view is
//! reported with Gaussian noise on each axis, or missed; and with some
//! probability the step's report is false, a point drawn uniformly in the
//! camera's footprint (something else in the image taken for the target),
//! whether the target is in view or not.
//!
//! Exact settings (the paper's) draw nothing and report the truth when the
//! target is in view, so worlds without a detector replay bit for bit.
//! Otherwise every step draws the same six numbers from the detector's own
//! stream, whatever it reports, so the other streams never shift.

use crate::world::settings::DetectorSettings;
use firmware_core::geometry::{FieldOfView, FovShape, TargetPosition, UavPosition, Vec2};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A detector and its random stream.
#[derive(Clone, Debug)]
pub struct Detector {
    settings: DetectorSettings,
    rng: ChaCha8Rng,
}

impl Detector {
    /// A detector drawing from `rng`.
    pub fn new(settings: DetectorSettings, rng: ChaCha8Rng) -> Self {
        Self { settings, rng }
    }

    /// This step's report of a target at `truth` (`in_view`: Algorithm 1
    /// sees it) by the camera of `fov` at `uav`.
    pub fn report(
        &mut self,
        in_view: bool,
        truth: &TargetPosition,
        uav: &UavPosition,
        fov: &FieldOfView,
    ) -> Option<TargetPosition> {
        let s = self.settings;
        if s.is_exact() {
            return in_view.then_some(*truth);
        }
        let u: [f32; 6] = core::array::from_fn(|_| self.rng.random::<f32>());
        if u[0] < s.false_report_probability {
            let r = fov.footprint_radius(uav.z());
            let offset = match fov.shape() {
                FovShape::Circle => {
                    let (sin, cos) = (std::f32::consts::TAU * u[4]).sin_cos();
                    Vec2::new(cos, sin) * (r * u[5].sqrt())
                }
                FovShape::Square => Vec2::new(2.0 * u[4] - 1.0, 2.0 * u[5] - 1.0) * r,
            };
            return Some(TargetPosition::saturating(uav.horizontal() + offset));
        }
        if !in_view || u[1] < s.miss_probability {
            return None;
        }
        // Box–Muller: two independent normal draws from two uniforms.
        let radius = (-2.0 * (1.0 - u[2]).ln()).sqrt() * s.noise_m;
        let (sin, cos) = (std::f32::consts::TAU * u[3]).sin_cos();
        let noisy = truth.horizontal() + Vec2::new(cos, sin) * radius;
        Some(TargetPosition::saturating(noisy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn camera() -> (UavPosition, FieldOfView) {
        let uav = UavPosition::new(50.0, 50.0, 10.0).unwrap();
        (uav, FieldOfView::new(30.0, FovShape::Circle).unwrap())
    }

    #[test]
    fn exact_settings_report_the_truth_in_view_and_nothing_else() {
        let (uav, fov) = camera();
        let mut d = Detector::new(DetectorSettings::default(), ChaCha8Rng::seed_from_u64(1));
        let truth = TargetPosition::new(52.0, 49.0).unwrap();
        assert_eq!(d.report(true, &truth, &uav, &fov), Some(truth));
        assert_eq!(d.report(false, &truth, &uav, &fov), None);
    }

    #[test]
    fn reports_have_the_noise_misses_and_false_reports_asked_for() {
        let (uav, fov) = camera();
        let truth = TargetPosition::new(50.0, 50.0).unwrap();
        let noisy = DetectorSettings {
            noise_m: 1.0,
            miss_probability: 0.1,
            false_report_probability: 0.0,
        };
        let mut d = Detector::new(noisy, ChaCha8Rng::seed_from_u64(2));
        let n = 40_000;
        let (mut none, mut squares) = (0, 0.0f64);
        for _ in 0..n {
            match d.report(true, &truth, &uav, &fov) {
                None => none += 1,
                Some(p) => {
                    let e = p.horizontal() - truth.horizontal();
                    squares += f64::from(e.x * e.x + e.y * e.y);
                }
            }
        }
        let missed = f64::from(none) / f64::from(n);
        assert!((missed - 0.1).abs() < 0.01, "{missed}");
        // σ = 1 on each axis: a mean square distance of 2 m².
        let mean_square = squares / f64::from(n - none);
        assert!((mean_square - 2.0).abs() < 0.1, "{mean_square}");
        // False reports, out of view too, inside the footprint.
        let lying = DetectorSettings {
            false_report_probability: 0.1,
            ..noisy
        };
        let mut d = Detector::new(lying, ChaCha8Rng::seed_from_u64(3));
        let radius = fov.footprint_radius(uav.z());
        let mut out = 0;
        for _ in 0..n {
            if let Some(p) = d.report(false, &truth, &uav, &fov) {
                assert!((p.horizontal() - uav.horizontal()).norm() <= radius + 1e-4);
                out += 1;
            }
        }
        let rate = f64::from(out) / f64::from(n);
        assert!((rate - 0.1).abs() < 0.01, "{rate}");
    }
}
