//! Keeping a [`RoadBelief`] step by step from the camera's reports, and
//! the target's speed measured from them: what the controller (and the
//! host's belief tracker) know of a target on its roads.
//!
//! The speed is the mean distance between consecutive reports the belief
//! explains (the first after a start-over anchors the next), each put back on its road first (so a report's error across
//! the road does not count) and measured along the grid (east plus north:
//! a turn's path length). The mean is running over the first
//! [`SPEED_MEMORY_PAIRS`] pairs and exponential after them, so it follows
//! a target whose speed changes from one road to the next. A pair further
//! apart than the largest speed plus two gates is dropped as a mismatch.
//!
//! Two steps in a row with a report the belief does not explain start it
//! over from the report, the speed forgotten ([`START_OVER_AFTER_UNEXPLAINED`]):
//! a wrong speed estimate would otherwise leave every later report
//! unexplained, and the controller blind to a target in view.
//!
//! ## Guarantees
//!
//! - Fixed memory, no panics; a step that is not the one after the last
//!   (a held or missed decision) makes the belief start over, and breaks
//!   the chain of consecutive reports.

use crate::belief::{ReportFit, RoadBelief, TargetMotion, TargetRoads};
use crate::geometry::{FieldOfView, ObstacleMap, TargetPosition, UavPosition, Vec2};

/// Report pairs the speed's mean weighs alike before it forgets the oldest
/// (an exponential mean with weight `1 / SPEED_MEMORY_PAIRS`).
pub const SPEED_MEMORY_PAIRS: u32 = 4;
/// Steps in a row with a report the belief does not explain after which
/// the tracker starts over from the report and forgets the speed: the
/// belief, or the speed it predicts by, is wrong (a false report rarely
/// comes twice in a row, and a wrong speed would keep every report of the
/// target unexplained).
pub const START_OVER_AFTER_UNEXPLAINED: u8 = 2;

/// The target's speed from consecutive reports.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpeedEstimate {
    /// The last explained report, on its road, and its step.
    last: Option<(u32, Vec2)>,
    mean_m: f32,
    pairs: u32,
}

impl SpeedEstimate {
    /// Metres a step, once two consecutive reports were explained.
    pub fn speed_m(&self) -> Option<f32> {
        (self.pairs > 0).then_some(self.mean_m)
    }

    /// Step `step`'s report `report`, which the belief found `fit`.
    fn observe(
        &mut self,
        roads: &TargetRoads,
        step: u32,
        report: Option<&TargetPosition>,
        fit: ReportFit,
    ) {
        let Some(report) = report else {
            return;
        };
        let on_road = roads.grid().nearest_on_road(report.horizontal());
        match fit {
            ReportFit::Explained => {}
            ReportFit::StartedOver => {
                self.last = Some((step, on_road));
                return;
            }
            ReportFit::NoReport | ReportFit::Unexplained => {
                self.last = None;
                return;
            }
        }
        if let Some((at, before)) = self.last {
            let d = on_road - before;
            let along = d.x.abs() + d.y.abs();
            let largest = roads.assumed().max_speed_m + 2.0 * roads.gate_m();
            if at.checked_add(1) == Some(step) && along <= largest {
                self.pairs = self.pairs.saturating_add(1);
                let weight = 1.0 / self.pairs.min(SPEED_MEMORY_PAIRS) as f32;
                self.mean_m += weight * (along - self.mean_m);
            }
        }
        self.last = Some((step, on_road));
    }
}

/// A belief kept from decision to decision, with the speed it predicts by.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RoadTracker {
    belief: RoadBelief,
    speed: SpeedEstimate,
    /// The decision the belief is about; `None` when it is stale (no
    /// decision yet, or a step held before the camera was read).
    step: Option<u32>,
    /// Steps in a row whose report the belief did not explain.
    unexplained: u8,
}

impl RoadTracker {
    /// Nothing known yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Where the target may be.
    pub fn belief(&self) -> &RoadBelief {
        &self.belief
    }

    /// The speed measured so far.
    pub fn speed(&self) -> &SpeedEstimate {
        &self.speed
    }

    /// The motion the next prediction assumes.
    pub fn motion(&self, roads: &TargetRoads) -> TargetMotion {
        roads.motion(self.speed.speed_m())
    }

    /// Marks the belief stale: the next update starts it over.
    pub fn interrupt(&mut self) {
        self.step = None;
    }

    /// Decision `step`'s camera (`seen`, from `uav`): the belief predicted
    /// and corrected when it is about the step before, else started over;
    /// the speed measured from the report when the belief explains it.
    /// Returns what the belief made of the report.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        step: u32,
        roads: &TargetRoads,
        seen: Option<&TargetPosition>,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) -> ReportFit {
        let fresh = self.step.is_some_and(|b| b.checked_add(1) == Some(step));
        let motion = self.motion(roads);
        let mut fit = self
            .belief
            .update(fresh, roads, &motion, seen, uav, obstacles, fov);
        self.unexplained = match fit {
            ReportFit::Unexplained => self.unexplained.saturating_add(1),
            _ => 0,
        };
        if let Some(report) = seen.filter(|_| self.unexplained >= START_OVER_AFTER_UNEXPLAINED) {
            self.belief.start_seen_at(roads, report);
            self.speed = SpeedEstimate::default();
            self.unexplained = 0;
            fit = ReportFit::StartedOver;
        }
        self.speed.observe(roads, step, seen, fit);
        self.step = Some(step);
        fit
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::belief::TargetAssumptions;
    use crate::roads::RoadGrid;

    fn roads() -> TargetRoads {
        TargetRoads::new(
            RoadGrid::new(100.0, 25.0).unwrap(),
            TargetAssumptions::DEFAULT,
        )
        .unwrap()
    }

    #[test]
    fn the_speed_is_measured_along_the_roads_round_a_turn() {
        let roads = roads();
        let mut speed = SpeedEstimate::default();
        // East along y = 50 from x = 15, turning north at x = 25: 4 m a
        // step, the reports 0.5 m off their road.
        let path = [
            (15.0, 50.5),
            (19.0, 49.5),
            (23.0, 50.5),
            (25.5, 52.0),
            (24.5, 56.0),
        ];
        for (step, (x, y)) in path.iter().enumerate() {
            let report = TargetPosition::new(*x, *y).unwrap();
            speed.observe(&roads, step as u32, Some(&report), ReportFit::Explained);
        }
        assert_eq!(speed.speed_m(), Some(4.0));
        // A gap breaks the chain; an unexplained report is no anchor.
        let far = TargetPosition::new(25.0, 62.0).unwrap();
        speed.observe(&roads, 6, Some(&far), ReportFit::Explained);
        assert_eq!(speed.speed_m(), Some(4.0));
        let wrong = TargetPosition::new(25.0, 70.0).unwrap();
        speed.observe(&roads, 7, Some(&wrong), ReportFit::Unexplained);
        let next = TargetPosition::new(25.0, 74.0).unwrap();
        speed.observe(&roads, 8, Some(&next), ReportFit::Explained);
        assert_eq!(speed.speed_m(), Some(4.0));
    }

    #[test]
    fn the_mean_follows_a_new_speed() {
        let roads = roads();
        let mut speed = SpeedEstimate::default();
        let mut x = 1.0;
        for step in 0..20u32 {
            x += if step < 10 { 2.0 } else { 4.0 };
            let report = TargetPosition::new(x, 0.0).unwrap();
            speed.observe(&roads, step, Some(&report), ReportFit::Explained);
        }
        let v = speed.speed_m().unwrap();
        assert!((v - 4.0).abs() < 0.2, "{v}");
        // A jump further than any speed is not a pair.
        let jump = TargetPosition::new(x + 30.0, 0.0).unwrap();
        speed.observe(&roads, 20, Some(&jump), ReportFit::Explained);
        assert_eq!(speed.speed_m(), Some(v));
    }

    #[test]
    fn without_a_measured_speed_every_speed_up_to_the_largest_is_predicted() {
        let roads = roads();
        let tracker = RoadTracker::new();
        let motion = tracker.motion(&roads);
        assert_eq!(motion.speed_m - motion.spread_m, 0.0);
        assert_eq!(motion.speed_m + motion.spread_m, 8.0);
    }

    #[test]
    fn a_wrong_speed_does_not_lock_the_target_out() {
        // Measured at 1 m a step, the target then drives 4 m: its reports
        // fall outside every predicted state. The second such report in a
        // row starts the belief over there, the speed forgotten, and the
        // reports after it are explained again.
        let roads = roads();
        let fov = FieldOfView::new(30.0, crate::geometry::FovShape::Circle).unwrap();
        let obstacles = ObstacleMap::new();
        let mut tracker = RoadTracker::new();
        let mut fits = heapless::Vec::<ReportFit, 16>::new();
        let mut x = 2.0;
        for step in 0..12u32 {
            x += if step < 5 { 1.0 } else { 4.0 };
            let report = TargetPosition::new(x, 50.0).unwrap();
            let uav = UavPosition::new(x, 50.0, 20.0).unwrap();
            let fit = tracker.update(step, &roads, Some(&report), &uav, &obstacles, &fov);
            fits.push(fit).unwrap();
        }
        assert_eq!(fits[4], ReportFit::Explained);
        assert_eq!(
            &fits[5..7],
            &[ReportFit::Unexplained, ReportFit::StartedOver]
        );
        assert!(
            fits[8..].iter().all(|f| *f == ReportFit::Explained),
            "{fits:?}"
        );
        let v = tracker.speed().speed_m().unwrap();
        assert!((v - 4.0).abs() < 1e-3, "{v}");
    }
}
