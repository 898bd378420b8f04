//! How a multicopter flies a stream of setpoints: the autopilot's position
//! controller and the airframe's response, in one small model.
//!
//! The paper's world moves the UAV exactly one step per action
//! ([`VehicleModel::Ideal`]). A real autopilot flies a position target
//! through a cascade with limits, so a 5 m step takes longer than a second
//! from a standstill. The model here is that cascade, per axis group
//! (horizontal, vertical), with the autopilots' own parameter names and
//! defaults:
//!
//! 1. **Position loop**: a velocity from the position error, plus the
//!    setpoint's velocity feed-forward, limited to the speed limits. PX4 is
//!    linear (`MPC_XY_P`, `MPC_Z_P`; `PositionControl::_positionControl`);
//!    ArduPilot's shaping is its square-root controller (`sqrt_controller`
//!    with `PSC_POSXY_P` and the acceleration limit `WPNAV_ACCEL`), which
//!    brakes at the acceleration limit rather than exponentially.
//! 2. **Velocity loop**: an acceleration from the velocity error (PID,
//!    `MPC_XY_VEL_P/I/D_ACC`, `PSC_VELXY_P/I`), limited in norm (PX4: the
//!    tilt limit `MPC_TILTMAX_AIR`; ArduPilot: `WPNAV_ACCEL`,
//!    `WPNAV_ACCEL_Z`) and in rate (ArduPilot's `PSC_JERK_XY`/`_Z`).
//! 3. **Response**: the airframe reaches the commanded acceleration with a
//!    first-order lag (attitude and thrust loops), identified against a real
//!    PX4 SITL (`sim-host identify`, `reports/dynamics/`).
//!
//! **Wind** acts on the closed loop: it moves the air the vehicle flies in
//! (`p' = v + w`), and both loops see the ground-referenced error it makes,
//! so they push back as a real controller does. A gust is the simulator's
//! per-step drift spread over the step (1 m per step at strength 2 is a
//! 1 m/s wind).
//!
//! Guarantees: the model allocates nothing, reads no clock and draws no
//! random number; the same setpoints and wind give the same trajectory.

use mavlink_bridge::protocol::setpoint::Reference;
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
const G: f32 = 9.806_65;

/// Which vehicle flies the simulator's setpoints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleModel {
    /// The paper's world: each action moves the UAV exactly one step (plus
    /// the wind's drift) within the step.
    #[default]
    Ideal,
    /// PX4's multicopter position controller with its defaults.
    Px4,
    /// ArduCopter's GUIDED position controller with its defaults.
    Ardupilot,
}

impl VehicleModel {
    /// The controller's parameters; `None` for the ideal world.
    pub fn controller(self) -> Option<PositionController> {
        match self {
            VehicleModel::Ideal => None,
            VehicleModel::Px4 => Some(PositionController::px4()),
            VehicleModel::Ardupilot => Some(PositionController::ardupilot()),
        }
    }
}

/// How the position error becomes a velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PositionLaw {
    /// `v = k·e` (PX4).
    Linear,
    /// ArduPilot's `sqrt_controller`: linear near the target, then the
    /// speed from which the acceleration limit stops the vehicle at it.
    SquareRoot,
}

/// One axis group's gains and limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisLimits {
    /// Position gain, 1/s.
    pub position_gain: f32,
    /// Velocity loop P, I and D gains (1/s, 1/s², dimensionless).
    pub velocity_pid: [f32; 3],
    /// Speed limit away from zero: horizontal norm, or up (vertical), m/s.
    pub speed_up_mps: f32,
    /// Vertical: descent speed limit, m/s (horizontal: unused).
    pub speed_down_mps: f32,
    /// Acceleration limit (norm), m/s².
    pub accel_mps2: f32,
    /// Jerk limit, m/s³ (`f32::INFINITY`: none).
    pub jerk_mps3: f32,
}

/// A multicopter position controller and its airframe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionController {
    /// Position law (both axis groups).
    pub law: PositionLaw,
    /// Horizontal (east, north).
    pub horizontal: AxisLimits,
    /// Vertical (up).
    pub vertical: AxisLimits,
    /// The airframe's response time constant to an acceleration command, s.
    pub response_s: f32,
    /// The airframe's linear drag per unit mass, 1/s: what slows it in
    /// still air (PX4 SIH's airframe: `SIH_KDV` / `SIH_MASS` = 1 N·s/m per
    /// kg). The velocity loop's integral works it off only slowly, so a
    /// position step is flown well below the speed limit.
    pub drag_per_s: f32,
}

impl PositionController {
    /// PX4 (`mc_pos_control` defaults, v1.16): `MPC_XY_P` 0.95,
    /// `MPC_XY_VEL_P/I/D_ACC` 1.8 / 0.4 / 0.2, `MPC_XY_VEL_MAX` 12 m/s, the
    /// tilt limit `MPC_TILTMAX_AIR` 45° (g·tan 45° of horizontal
    /// acceleration); `MPC_Z_P` 1, `MPC_Z_VEL_P/I/D_ACC` 4 / 2 / 0,
    /// `MPC_Z_VEL_MAX_UP/DN` 3 / 1.5 m/s. Offboard position setpoints go
    /// straight to `PositionControl`: `MPC_ACC_HOR` and `MPC_JERK_AUTO`
    /// shape only AUTO and goto setpoints. The response time is identified.
    pub fn px4() -> Self {
        Self {
            law: PositionLaw::Linear,
            horizontal: AxisLimits {
                position_gain: 0.95,
                velocity_pid: [1.8, 0.4, 0.2],
                speed_up_mps: 12.0,
                speed_down_mps: 12.0,
                accel_mps2: G,
                jerk_mps3: f32::INFINITY,
            },
            vertical: AxisLimits {
                position_gain: 1.0,
                velocity_pid: [4.0, 2.0, 0.0],
                speed_up_mps: 3.0,
                speed_down_mps: 1.5,
                accel_mps2: G,
                jerk_mps3: f32::INFINITY,
            },
            response_s: PX4_RESPONSE_S,
            drag_per_s: SIH_DRAG_PER_S,
        }
    }

    /// ArduCopter GUIDED (defaults): `WPNAV_SPEED` 10 m/s, `WPNAV_ACCEL`
    /// 2.5 m/s², `PSC_JERK_XY` 5 m/s³, `PSC_POSXY_P` 1, `PSC_VELXY_P/I/D`
    /// 2 / 1 / 0.5; `WPNAV_SPEED_UP/DN` 2.5 / 1.5 m/s, `WPNAV_ACCEL_Z`
    /// 1 m/s², `PSC_JERK_Z` 5 m/s³, `PSC_POSZ_P` 1, `PSC_VELZ_P` 5. Not
    /// identified decision by decision against a real ArduPilot (its SITL
    /// takes an hour to build): its response time is PX4's and its drag is
    /// calibrated to one measured figure ([`ARDUPILOT_DRAG_PER_S`]).
    pub fn ardupilot() -> Self {
        Self {
            law: PositionLaw::SquareRoot,
            horizontal: AxisLimits {
                position_gain: 1.0,
                velocity_pid: [2.0, 1.0, 0.5],
                speed_up_mps: 10.0,
                speed_down_mps: 10.0,
                accel_mps2: 2.5,
                jerk_mps3: 5.0,
            },
            vertical: AxisLimits {
                position_gain: 1.0,
                velocity_pid: [5.0, 0.0, 0.0],
                speed_up_mps: 2.5,
                speed_down_mps: 1.5,
                accel_mps2: 1.0,
                jerk_mps3: 5.0,
            },
            response_s: PX4_RESPONSE_S,
            drag_per_s: ARDUPILOT_DRAG_PER_S,
        }
    }
}

/// PX4 SIH's airframe drag, `SIH_KDV` / `SIH_MASS` (defaults 1 and 1 kg).
pub const SIH_DRAG_PER_S: f32 = 1.0;

/// The ArduPilot model's drag: calibrated, not identified. With it the
/// shipped policy covers a median 2.37 m per decision in the simulator
/// (target 2.5 m/s, no obstacles), where a flight on ArduPilot copter SITL
/// with its defaults covered a median 2.40 m (max 2.97 m); TIME over 500
/// steps is then 57 % in the simulator against the 61 % measured there.
pub const ARDUPILOT_DRAG_PER_S: f32 = 0.4;

/// The airframe's response time under PX4 SIH, identified with
/// `sim-host identify` against a real PX4 SITL flight.
pub const PX4_RESPONSE_S: f32 = 0.3;

/// A vehicle flying setpoints: its state and its controller's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vehicle {
    controller: PositionController,
    position: [f32; 3],
    velocity: [f32; 3],
    acceleration: [f32; 3],
    /// The velocity's rate of change (thrust less drag): what the velocity
    /// loop's D term sees, as PX4's `_vel_dot`.
    velocity_rate: [f32; 3],
    /// The acceleration command of the last tick (for the jerk limit).
    command: [f32; 3],
    integral: [f32; 3],
}

impl Vehicle {
    /// At rest at `position` (ENU metres).
    pub fn at_rest(controller: PositionController, position: [f32; 3]) -> Self {
        Self {
            controller,
            position,
            velocity: [0.0; 3],
            acceleration: [0.0; 3],
            velocity_rate: [0.0; 3],
            command: [0.0; 3],
            integral: [0.0; 3],
        }
    }

    /// ENU metres.
    pub fn position(&self) -> [f32; 3] {
        self.position
    }

    /// Ground velocity without the wind, ENU m/s.
    pub fn velocity(&self) -> [f32; 3] {
        self.velocity
    }

    /// Speed, m/s (3-D).
    pub fn speed(&self) -> f32 {
        norm3(self.velocity)
    }

    /// Flies `reference` for `dt_s` seconds in a wind of `wind` (east,
    /// north; m/s).
    pub fn tick(&mut self, reference: &Reference, wind: [f32; 2], dt_s: f32) {
        let c = self.controller;
        let ground = [
            self.velocity[0] + wind[0],
            self.velocity[1] + wind[1],
            self.velocity[2],
        ];
        let ff = reference.velocity.unwrap_or([0.0; 3]);
        let e = [
            reference.position[0] - self.position[0],
            reference.position[1] - self.position[1],
            reference.position[2] - self.position[2],
        ];
        // 1. Position loop.
        let exy = (e[0] * e[0] + e[1] * e[1]).sqrt();
        let vxy = position_speed(c.law, &c.horizontal, exy);
        let scale = if exy > 1e-6 { vxy / exy } else { 0.0 };
        let mut v_sp = [e[0] * scale + ff[0], e[1] * scale + ff[1], 0.0];
        limit_norm2(&mut v_sp, c.horizontal.speed_up_mps);
        let vz = position_speed(c.law, &c.vertical, e[2].abs()).copysign(e[2]) + ff[2];
        v_sp[2] = vz.clamp(-c.vertical.speed_down_mps, c.vertical.speed_up_mps);
        // 2. Velocity loop (PID on the ground velocity; D on its rate).
        let mut a_sp = [0.0; 3];
        let limits = [c.horizontal, c.horizontal, c.vertical];
        for i in 0..3 {
            let [p, _, d] = limits[i].velocity_pid;
            let ev = v_sp[i] - ground[i];
            a_sp[i] = p * ev + self.integral[i] - d * self.velocity_rate[i];
        }
        let saturated_xy = limit_norm2(&mut a_sp, c.horizontal.accel_mps2);
        let az = a_sp[2].clamp(-c.vertical.accel_mps2, c.vertical.accel_mps2);
        let saturated_z = az != a_sp[2];
        a_sp[2] = az;
        for i in 0..3 {
            let saturated = if i < 2 { saturated_xy } else { saturated_z };
            if !saturated {
                let int = limits[i].velocity_pid[1];
                self.integral[i] += int * (v_sp[i] - ground[i]) * dt_s;
            }
        }
        // Jerk limits: the command moves at most `jerk·dt` a tick.
        let mut step = [
            a_sp[0] - self.command[0],
            a_sp[1] - self.command[1],
            a_sp[2] - self.command[2],
        ];
        limit_norm2(&mut step, c.horizontal.jerk_mps3 * dt_s);
        let jz = c.vertical.jerk_mps3 * dt_s;
        step[2] = step[2].clamp(-jz, jz);
        for (command, step) in self.command.iter_mut().zip(step) {
            *command += step;
        }
        // 3. The airframe follows with a first-order lag.
        let follow = 1.0 - (-dt_s / c.response_s.max(1e-3)).exp();
        for i in 0..3 {
            self.acceleration[i] += (self.command[i] - self.acceleration[i]) * follow;
            self.velocity_rate[i] = self.acceleration[i] - c.drag_per_s * self.velocity[i];
            self.velocity[i] += self.velocity_rate[i] * dt_s;
            self.position[i] += ground_after(self.velocity[i], wind, i) * dt_s;
        }
    }

    /// At rest within a centimetre of `goal` with nothing left to correct:
    /// placed exactly there, its controller reset (a vehicle that holds a
    /// point is at rest at it, as the simulator's episodes start).
    pub fn settle_at(&mut self, goal: [f32; 3]) -> bool {
        let d = [
            goal[0] - self.position[0],
            goal[1] - self.position[1],
            goal[2] - self.position[2],
        ];
        let settled = norm3(d) < 0.01 && self.speed() < 0.01 && norm3(self.acceleration) < 0.01;
        if settled {
            self.rest_at(goal);
        }
        settled
    }

    /// At rest at `position`, its controller reset (on the ground, or
    /// settled).
    pub fn rest_at(&mut self, position: [f32; 3]) {
        *self = Self::at_rest(self.controller, position);
    }
}

/// The speed the position loop asks for at `error` metres from the target.
fn position_speed(law: PositionLaw, axis: &AxisLimits, error: f32) -> f32 {
    let k = axis.position_gain;
    match law {
        PositionLaw::Linear => k * error,
        PositionLaw::SquareRoot => {
            // ArduPilot `sqrt_controller(error, p, second_ord_lim)`.
            let a = axis.accel_mps2;
            let linear = a / (k * k);
            if error > linear {
                (2.0 * a * (error - linear / 2.0)).sqrt()
            } else {
                k * error
            }
        }
    }
}

fn ground_after(velocity: f32, wind: [f32; 2], axis: usize) -> f32 {
    velocity + wind.get(axis).copied().unwrap_or(0.0)
}

fn norm3(v: [f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Scales the horizontal part of `v` to at most `limit`; whether it had to.
fn limit_norm2(v: &mut [f32; 3], limit: f32) -> bool {
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if n > limit {
        v[0] *= limit / n;
        v[1] *= limit / n;
        true
    } else {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink_bridge::protocol::setpoint::Shaping;

    /// Flies `shaping`'s step of `step` metres east for `seconds` from rest;
    /// the distance covered after each second.
    fn covered(c: PositionController, shaping: Shaping, seconds: u64) -> Vec<f32> {
        let mut v = Vehicle::at_rest(c, [0.0, 0.0, 10.0]);
        let mut out = Vec::new();
        for s in 0..seconds {
            let from = v.position();
            let to = [from[0] + 5.0, from[1], 10.0];
            let stream = shaping.step(from, to, s * 1000, 1000);
            for t in 0..100 {
                let r = stream.reference(s * 1000 + t / 5 * 50);
                v.tick(&r, [0.0; 2], 0.01);
            }
            out.push(v.position()[0] - from[0]);
        }
        out
    }

    #[test]
    fn a_position_target_from_rest_is_not_reached_within_the_step() {
        for c in [PositionController::px4(), PositionController::ardupilot()] {
            let d = covered(c, Shaping::PositionOnly, 10);
            assert!(d.iter().all(|&m| m > 0.2 && m < 4.5), "{d:?}");
        }
    }

    #[test]
    fn feed_forward_keeps_the_steps_speed() {
        let px4 = covered(PositionController::px4(), Shaping::FeedForward, 10);
        // From the third step on, above 80 % of the 5 m step (the drag
        // keeps it below).
        assert!(px4[2..].iter().all(|&m| m > 4.0 && m < 5.0), "{px4:?}");
        let only = covered(PositionController::px4(), Shaping::PositionOnly, 10);
        assert!(px4.iter().sum::<f32>() > only.iter().sum::<f32>() + 10.0);
    }

    #[test]
    fn climbs_respect_the_speed_limit() {
        let c = PositionController::ardupilot();
        let mut v = Vehicle::at_rest(c, [0.0, 0.0, 10.0]);
        let r = Reference {
            position: [0.0, 0.0, 30.0],
            velocity: None,
        };
        for _ in 0..3000 {
            v.tick(&r, [0.0; 2], 0.01);
            assert!(v.velocity()[2] <= 2.5 + 1e-3);
        }
        assert!((v.position()[2] - 30.0).abs() < 0.5, "{:?}", v.position());
    }

    #[test]
    fn a_steady_wind_is_rejected_not_followed() {
        let mut v = Vehicle::at_rest(PositionController::px4(), [0.0, 0.0, 10.0]);
        let r = Reference {
            position: [0.0, 0.0, 10.0],
            velocity: None,
        };
        for _ in 0..3000 {
            v.tick(&r, [1.0, 0.0], 0.01);
        }
        // The velocity loop's integral holds the vehicle against the wind.
        assert!(v.position()[0].abs() < 0.05, "{:?}", v.position());
    }

    #[test]
    fn a_held_point_settles_exactly() {
        let mut v = Vehicle::at_rest(PositionController::px4(), [0.0, 0.0, 10.0]);
        let goal = [3.0, -2.0, 12.0];
        let r = Reference {
            position: goal,
            velocity: None,
        };
        let mut settled = false;
        for _ in 0..3000 {
            v.tick(&r, [0.0; 2], 0.01);
            if v.settle_at(goal) {
                settled = true;
                break;
            }
        }
        assert!(settled);
        assert_eq!(v, Vehicle::at_rest(PositionController::px4(), goal));
    }
}
