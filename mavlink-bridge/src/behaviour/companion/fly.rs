//! The decision loop: one look at each step boundary, by the host flight
//! loop's rules ([`crate::flight`]).

use super::*;

impl Companion {
    /// One look at the decision loop (the host's [`crate::flight`] rules).
    pub(super) fn fly(
        &mut self,
        now: u64,
        vehicle: VehicleState,
        pilot: &mut impl FnMut(u64, &Observation) -> (Decision, u32),
        out: &mut impl FnMut(Output<'_>),
    ) -> Phase {
        let flight = self.config.flight;
        if self.heartbeat_lost(now) {
            return Phase::Finished(FlightEnd::HeartbeatLost);
        }
        if self.rebooted {
            return Phase::Finished(FlightEnd::VehicleRebooted);
        }
        if !vehicle.flavour.is_guided(vehicle.custom_mode) {
            return Phase::Finished(FlightEnd::Yielded {
                custom_mode: vehicle.custom_mode,
            });
        }
        if !vehicle.armed {
            return Phase::Finished(FlightEnd::Disarmed);
        }
        let clock_ms = self.vehicle_now_ms(now);
        let l = &mut self.flight;
        let next = match (l.boundary, self.fix) {
            (Some(b), _) => b,
            (None, Some(f)) if f.time_ms >= l.settle_until => {
                l.boundary = Some(f.time_ms);
                l.first_ms = Some(f.time_ms);
                f.time_ms
            }
            _ => return Phase::Flying,
        };
        let step = l.step;
        let fresh = self
            .fix
            .filter(|f| f.time_ms >= next && l.used_fix != Some(f.time_ms));
        if let Some(f) = fresh {
            let behind = self
                .target
                .is_some_and(|r| flight.is_behind(r.time_ms, f.time_ms));
            if behind && clock_ms < next + flight.target_wait_ms {
                return Phase::Flying;
            }
        }
        let mut record = DecisionRecord {
            step,
            time_ms: 0,
            kind: BoundaryKind::Last,
            observation: Observation {
                uav: [0.0; 3],
                target: None,
            },
            q: [f32::NAN; ACTION_COUNT],
            command: None,
            flags: 0,
            mask: 0,
            cost: 0,
        };
        let hold = Some(command_code(Command::Hold) as u8);
        if let Some(f) = fresh {
            l.used_fix = Some(f.time_ms);
            let target = self
                .target
                .filter(|r| !flight.is_behind(r.time_ms, f.time_ms))
                .map(|r| [r.enu[0], r.enu[1]]);
            let lost = self
                .target
                .is_none_or(|r| clock_ms.saturating_sub(r.time_ms) > flight.target_lost_ms)
                && f.time_ms >= l.first_ms.unwrap_or(0) + flight.target_lost_ms;
            let observation = Observation { uav: f.enu, target };
            record.time_ms = f.time_ms as u32;
            record.observation = observation;
            if step == self.steps {
                // The last boundary: nothing more to fly.
            } else if lost {
                // One hold point for the whole loss.
                let at = *l.lost_hold.get_or_insert(f.enu);
                self.stream_setpoint(Some(Stream::Hold(at)), now, out);
                record.kind = BoundaryKind::TargetLost;
                record.command = hold;
            } else {
                l.lost_hold = None;
                let (d, cost) = pilot(f.time_ms, &observation);
                let setpoint = d
                    .setpoint
                    .map_or(f.enu, |p| [p.horizontal().x, p.horizontal().y, p.z()]);
                let shaped = flight
                    .shaping
                    .step(f.enu, setpoint, f.time_ms, flight.period_ms);
                self.stream_setpoint(Some(shaped), now, out);
                record = DecisionRecord::decided(step, f.time_ms, &observation, &d, cost);
            }
        } else if clock_ms >= next + flight.stale_ms {
            // Hold where the vehicle last said it was.
            let hold_at = self.fix.map_or(self.start, |f| f.enu);
            self.stream_setpoint(Some(Stream::Hold(hold_at)), now, out);
            record.time_ms = clock_ms as u32;
            record.kind = if step == self.steps {
                BoundaryKind::Last
            } else {
                BoundaryKind::StaleTelemetry
            };
            record.observation.uav = hold_at;
            record.command = (step < self.steps).then_some(hold).flatten();
        } else {
            return Phase::Flying;
        }
        out(Output::Record(&record));
        let l = &mut self.flight;
        l.boundary = Some(next + flight.period_ms);
        l.step += 1;
        if step < self.steps {
            return Phase::Flying;
        }
        match vehicle.flavour.end_custom_mode(flight.on_end) {
            Some(mode) => {
                let m = vehicle.flavour.set_custom_mode(self.config.vehicle, mode);
                self.start_command(m, false, now, out);
                Phase::HandingOver { mode }
            }
            None => {
                // ArduPilot's hold: a few setpoints at the last report, then silence.
                let here = self.fix.map_or(self.start, |f| f.enu);
                self.stream_setpoint(Some(Stream::Hold(here)), now, out);
                Phase::HoldingLast {
                    until_vehicle_ms: self.vehicle_now_ms(now)
                        + END_HOLD_PERIODS * self.config.setpoint_period_ms,
                }
            }
        }
    }
}
