//! The record of one episode: every step's positions, command, reward and
//! what the camera saw. The metrics are computed from it and it is written
//! as CSV.

use crate::world::env::{judge, Env, Judgement, StepOutcome};
use crate::world::reward::{classify, reward, RewardKind};
use crate::world::settings::ValidSettings;
use crate::world::target::JunctionPass;
use firmware_core::geometry::Obstacle;
use firmware_core::geometry::{
    collides_with_any, ObstacleMap, Sighting, TargetPosition, UavPosition, Vec2,
};
use firmware_core::safety::Command;
use firmware_core::track::TargetTrack;
use serde::Serialize;

/// One step, after it was flown. Step 0 is the start.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepRecord {
    /// Step index.
    pub t: u32,
    /// UAV east, metres.
    pub uav_x: f32,
    /// UAV north, metres.
    pub uav_y: f32,
    /// UAV altitude, metres.
    pub uav_z: f32,
    /// UAV altitude level.
    pub level: u8,
    /// Target east, metres.
    pub target_x: f32,
    /// Target north, metres.
    pub target_y: f32,
    /// Action index flown to get here (−1: hold, or the start).
    pub action: i8,
    /// Algorithm 1's reward (0 at the start).
    pub reward: f32,
    /// Its branch.
    pub kind: RewardKind,
    /// Target in the footprint.
    pub in_fov: bool,
    /// Sight line clear.
    pub line_of_sight_clear: bool,
    /// UAV inside an obstacle.
    pub collision: bool,
    /// Junction the target passed this step: "", "straight" or "turn".
    pub junction: &'static str,
    /// Whether the target's position is known at this step: always in the
    /// simulator; in a flight against a real autopilot, whether a report
    /// for this step arrived. A step without one is not visible, and has
    /// no distance (`target_x`, `target_y` NaN).
    pub target_known: bool,
}

impl StepRecord {
    /// Target in view: in the footprint and unobstructed.
    pub fn visible(&self) -> bool {
        self.in_fov && self.line_of_sight_clear
    }

    /// Horizontal distance UAV–target.
    pub fn horizontal_distance(&self) -> f32 {
        (self.uav_x - self.target_x).hypot(self.uav_y - self.target_y)
    }

    /// 3-D distance UAV–target (the target is on the ground).
    pub fn distance(&self) -> f32 {
        self.horizontal_distance().hypot(self.uav_z)
    }
}

/// One step observed outside the simulator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObservedStep {
    /// UAV, ENU metres.
    pub uav: [f32; 3],
    /// Target, east/north metres; `None` when no report of it came for
    /// this step (and no truth is known).
    pub target: Option<[f32; 2]>,
    /// Action flown to get here (−1: hold, or the start).
    pub action: i8,
    /// Junction the target passed: "", "straight" or "turn".
    pub junction: &'static str,
    /// The UAV's path here went through an obstacle (known from the SITL
    /// vehicle's truth; a real flight's reports say nothing of it).
    pub passed_through: bool,
}

/// A whole episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// Seed of the run.
    pub seed: u64,
    /// Episode index.
    pub episode: u64,
    /// The obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Step 0 (the start) then one record per step.
    pub steps: Vec<StepRecord>,
    /// Wall time of the episode, seconds (policy and simulator).
    pub wall_seconds: f64,
}

impl Trajectory {
    /// A trajectory starting at the environment's current state.
    pub fn start(env: &Env, episode: u64) -> Self {
        let mut steps = Vec::with_capacity(env.settings().raw().episode.max_steps as usize + 1);
        let percept = env.percept();
        let visible = percept.target_report.is_some();
        steps.push(record(env, Command::Hold, None, visible));
        Self {
            seed: env.seed(),
            episode,
            obstacles: env.obstacles().as_slice().to_vec(),
            steps,
            wall_seconds: 0.0,
        }
    }

    /// Appends the step just flown.
    pub fn push(&mut self, env: &Env, command: Command, outcome: &StepOutcome) {
        self.steps.push(record(
            env,
            command,
            Some(outcome),
            outcome.sighting.visible(),
        ));
    }

    /// A trajectory from positions observed elsewhere (a flight over
    /// MAVLink), judged exactly as [`Env::step`] judges its own.
    pub fn from_samples(
        settings: &ValidSettings,
        obstacles: &ObstacleMap,
        seed: u64,
        episode: u64,
        samples: &[ObservedStep],
    ) -> Self {
        let mut track = TargetTrack::new();
        let levels = settings.core().levels();
        let steps = samples
            .iter()
            .zip(0u32..)
            .map(|(s, t)| {
                let uav = UavPosition::saturating(Vec2::new(s.uav[0], s.uav[1]), s.uav[2]);
                let j = match s.target {
                    Some([x, y]) => {
                        let target = TargetPosition::saturating(Vec2::new(x, y));
                        let through = s.passed_through;
                        judge(settings, obstacles, &uav, &target, &mut track, t, through)
                    }
                    None => unseen(settings, obstacles, &uav, &mut track, t, s.passed_through),
                };
                let [target_x, target_y] = s.target.unwrap_or([f32::NAN; 2]);
                StepRecord {
                    t,
                    uav_x: s.uav[0],
                    uav_y: s.uav[1],
                    uav_z: s.uav[2],
                    level: levels.nearest_level(s.uav[2]),
                    target_x,
                    target_y,
                    action: s.action,
                    reward: if t == 0 { 0.0 } else { j.reward },
                    kind: j.kind,
                    in_fov: j.sighting.in_fov,
                    line_of_sight_clear: j.sighting.line_of_sight_clear,
                    collision: t > 0 && j.collision,
                    junction: s.junction,
                    target_known: s.target.is_some(),
                }
            })
            .collect();
        Self {
            seed,
            episode,
            obstacles: obstacles.as_slice().to_vec(),
            steps,
            wall_seconds: 0.0,
        }
    }

    /// Writes the steps as CSV.
    pub fn write_csv(&self, out: impl std::io::Write) -> csv::Result<()> {
        let mut writer = csv::Writer::from_writer(out);
        for step in &self.steps {
            writer.serialize(step)?;
        }
        writer.flush()?;
        Ok(())
    }
}

/// A step whose target nobody knows: not visible (and `t_nv` grows), its
/// collision judged as any other.
fn unseen(
    settings: &ValidSettings,
    obstacles: &ObstacleMap,
    uav: &UavPosition,
    track: &mut TargetTrack,
    t: u32,
    passed_through: bool,
) -> Judgement {
    let collision = passed_through || collides_with_any(uav, obstacles, 0.0);
    let kind = classify(collision, true, false);
    track.update(t, None);
    Judgement {
        kind,
        reward: reward(
            &settings.raw().reward,
            kind,
            0.0,
            uav.z(),
            track.steps_not_visible(),
        ),
        sighting: Sighting {
            in_fov: false,
            line_of_sight_clear: true,
        },
        collision,
    }
}

fn record(env: &Env, command: Command, outcome: Option<&StepOutcome>, visible: bool) -> StepRecord {
    let uav = env.uav_position();
    let target = env.target_position().horizontal();
    StepRecord {
        t: env.steps(),
        uav_x: uav.horizontal().x,
        uav_y: uav.horizontal().y,
        uav_z: uav.z(),
        level: env.uav().level(),
        target_x: target.x,
        target_y: target.y,
        action: match command {
            Command::Move(a) => a.index() as i8,
            Command::Hold => -1,
        },
        reward: outcome.map_or(0.0, |o| o.reward),
        kind: outcome.map_or(
            if visible {
                RewardKind::Visible
            } else {
                RewardKind::NotVisible
            },
            |o| o.kind,
        ),
        in_fov: outcome.map_or(visible, |o| o.sighting.in_fov),
        line_of_sight_clear: outcome.is_none_or(|o| o.sighting.line_of_sight_clear),
        collision: outcome.is_some_and(|o| o.collision),
        junction: match outcome.and_then(|o| o.junction).map(|j| j.pass) {
            None => "",
            Some(JunctionPass::Straight) => "straight",
            Some(JunctionPass::Turn) => "turn",
        },
        target_known: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::episode_metrics;
    use crate::world::settings::SimConfig;

    fn flight(target: impl Fn(usize) -> Option<[f32; 2]>) -> Trajectory {
        let mut c = SimConfig::default();
        c.world.obstacle_count = 0;
        let settings = c.validate().unwrap();
        let samples: Vec<ObservedStep> = (0..101)
            .map(|i| ObservedStep {
                uav: [50.0, 50.0, 15.0],
                target: target(i),
                action: -1,
                junction: "",
                passed_through: false,
            })
            .collect();
        Trajectory::from_samples(&settings, &ObstacleMap::new(), 1, 0, &samples)
    }

    #[test]
    fn a_target_that_never_reports_is_never_visible() {
        let t = flight(|_| None);
        let m = episode_metrics(&t, &SimConfig::default().evaluation);
        assert_eq!(m.time_pct, 0.0);
        assert!(m.dis.is_nan(), "no distance to an unknown target");
        assert_eq!(m.tracking_time_pct, 0.0);
        assert!(t.steps.iter().all(|s| !s.target_known && !s.visible()));
    }

    #[test]
    fn steps_without_a_report_count_as_unseen_and_have_no_distance() {
        // Reports on even steps only, the target right below the UAV.
        let t = flight(|i| (i % 2 == 0).then_some([50.0, 50.0]));
        let m = episode_metrics(&t, &SimConfig::default().evaluation);
        assert!((m.time_pct - 50.0).abs() < 1.0, "{}", m.time_pct);
        assert!(
            (m.dis_horizontal - 0.0).abs() < 1e-6,
            "{}",
            m.dis_horizontal
        );
        let odd = &t.steps[1];
        assert!(!odd.target_known && !odd.visible() && odd.target_x.is_nan());
    }
}
