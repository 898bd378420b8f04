//! Mean and 95% confidence interval of a metric over episodes (and seeds).
//!
//! The interval is Student's t on the episode values: `mean ± t_{0.975, n−1}·s/√n`.
//! Episodes of several seeds are pooled; each episode has its own obstacle
//! map, target path and wind, so they are independent draws.

use crate::eval::metrics::EpisodeMetrics;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Mean and half-width of the 95% interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Sample mean.
    pub mean: f64,
    /// Half-width of the 95% confidence interval (0 for one sample).
    pub ci95: f64,
    /// Number of samples.
    pub n: usize,
}

impl Estimate {
    /// The estimate of `values`.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                ci95: f64::NAN,
                n,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Self { mean, ci95: 0.0, n };
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
            .map(|d| d.inverse_cdf(0.975))
            .unwrap_or(1.96);
        Self {
            mean,
            ci95: t * (var / n as f64).sqrt(),
            n,
        }
    }

    /// `mean ± ci95` with `digits` decimals.
    pub fn display(&self, digits: usize) -> String {
        format!("{:.digits$} ± {:.digits$}", self.mean, self.ci95)
    }
}

/// Every metric of [`EpisodeMetrics`], aggregated.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Steps flown.
    pub steps: Estimate,
    /// DIS.
    pub dis: Estimate,
    /// Horizontal DIS.
    pub dis_horizontal: Estimate,
    /// TIME, steps.
    pub time_steps: Estimate,
    /// TIME, %.
    pub time_pct: Estimate,
    /// REW.
    pub rew: Estimate,
    /// Checkpoint Tracking Time, %.
    pub tracking_time_pct: Estimate,
    /// Checkpoint Tracking Success, %.
    pub tracking_success_pct: Estimate,
    /// RMSE.
    pub rmse: Estimate,
    /// AEE.
    pub aee: Estimate,
    /// AHE.
    pub ahe: Estimate,
    /// AGE.
    pub age: Estimate,
    /// Collisions per episode.
    pub collisions: Estimate,
    /// Obstructed steps per episode.
    pub obstructed_steps: Estimate,
    /// Evaluation seconds per episode.
    pub eval_seconds: Estimate,
}

impl Summary {
    /// Aggregates episodes.
    pub fn of(episodes: &[EpisodeMetrics]) -> Self {
        let e = |f: fn(&EpisodeMetrics) -> f64| {
            Estimate::of(&episodes.iter().map(f).collect::<Vec<_>>())
        };
        Self {
            steps: e(|m| f64::from(m.steps)),
            dis: e(|m| m.dis),
            dis_horizontal: e(|m| m.dis_horizontal),
            time_steps: e(|m| f64::from(m.time_steps)),
            time_pct: e(|m| m.time_pct),
            rew: e(|m| m.rew),
            tracking_time_pct: e(|m| m.tracking_time_pct),
            tracking_success_pct: e(|m| m.tracking_success_pct),
            rmse: e(|m| m.rmse),
            aee: e(|m| m.aee),
            ahe: e(|m| m.ahe),
            age: e(|m| m.age),
            collisions: e(|m| f64::from(m.collisions)),
            obstructed_steps: e(|m| f64::from(m.obstructed_steps)),
            eval_seconds: e(|m| m.eval_seconds),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interval_by_hand() {
        // mean 2, s = 1, n = 3: t_{0.975,2} = 4.3027, half-width 4.3027/√3.
        let e = Estimate::of(&[1.0, 2.0, 3.0]);
        assert_eq!(e.mean, 2.0);
        assert!(
            (e.ci95 - 4.302_652_7 / 3f64.sqrt()).abs() < 1e-5,
            "{}",
            e.ci95
        );
        assert_eq!(Estimate::of(&[5.0]).ci95, 0.0);
        assert!(Estimate::of(&[]).mean.is_nan());
    }
}
