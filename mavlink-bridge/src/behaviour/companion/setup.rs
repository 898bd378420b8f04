//! The set-up: commands with their acks and retries, and the phases from
//! the first heartbeat to the decision loop and from its end to the
//! hand-over, in each flavour's order.

use super::*;

impl Companion {
    pub(super) fn start_command(
        &mut self,
        message: MavMessage,
        retry_refused: bool,
        now: u64,
        out: &mut impl FnMut(Output<'_>),
    ) {
        let MavMessage::COMMAND_LONG(c) = &message else {
            return;
        };
        self.ack = None;
        self.pending = Some(Pending {
            command: c.command,
            message: message.clone(),
            attempt: 0,
            sent_at: now,
            retry_refused_until: retry_refused.then_some(now + REFUSED_RETRY_FOR_MS),
            resend_at: None,
        });
        out(Output::Send(&message));
    }

    /// The pending command's fate: `None` while it waits.
    pub(super) fn command_result(
        &mut self,
        now: u64,
        out: &mut impl FnMut(Output<'_>),
    ) -> Option<Result<(), CompanionError>> {
        let ack_timeout = self.local_ms(self.config.ack_timeout_ms);
        let retry_pause = self.local_ms(REFUSED_RETRY_MS);
        let p = self.pending.as_mut()?;
        let mut send = |p: &mut Pending| {
            if let MavMessage::COMMAND_LONG(c) = &mut p.message {
                c.confirmation = u8::try_from(p.attempt).unwrap_or(u8::MAX);
            }
            p.sent_at = now;
            out(Output::Send(&p.message));
        };
        if let Some(at) = p.resend_at {
            if now >= at {
                p.resend_at = None;
                p.attempt = 0;
                send(p);
            }
            return None;
        }
        match self.ack.take() {
            Some((command, result)) if command == p.command => match result {
                MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => {
                    self.pending = None;
                    Some(Ok(()))
                }
                _ if p.retry_refused_until.is_some_and(|until| now < until) => {
                    p.resend_at = Some(now + retry_pause);
                    None
                }
                result => {
                    let command = p.command;
                    self.pending = None;
                    Some(Err(CompanionError::Refused(command, result)))
                }
            },
            _ if now >= p.sent_at + ack_timeout => {
                p.attempt += 1;
                if p.attempt >= self.config.command_tries.max(1) {
                    let command = p.command;
                    self.pending = None;
                    return Some(Err(CompanionError::NoAck(command)));
                }
                send(p);
                None
            }
            _ => None,
        }
    }

    /// The phase after the set-up step `done`, in the flavour's order.
    pub(super) fn after(&self, done: Phase, flavour: Flavour, now: u64) -> Phase {
        let confirm = now + self.local_ms(self.config.confirm_ms);
        let climb = Phase::Climbing {
            deadline: now + self.config.takeoff_wait_ms,
        };
        match (flavour, done) {
            (Flavour::Px4, Phase::AwaitPosition { .. } | Phase::AwaitOrigin { .. }) => {
                Phase::Prestream {
                    until_vehicle_ms: self.vehicle_now_ms(now) + PRESTREAM_MS,
                }
            }
            (Flavour::Px4, Phase::Prestream { .. }) => Phase::Arming,
            (Flavour::Px4, Phase::ConfirmArmed { .. }) => Phase::Guiding,
            (Flavour::Px4, Phase::ConfirmGuided { .. }) => climb,
            (Flavour::ArduPilot, Phase::AwaitPosition { .. } | Phase::AwaitOrigin { .. }) => {
                Phase::Guiding
            }
            (Flavour::ArduPilot, Phase::ConfirmGuided { .. }) => Phase::Arming,
            (Flavour::ArduPilot, Phase::ConfirmArmed { .. }) => Phase::TakingOff,
            (Flavour::ArduPilot, Phase::TakingOff) => climb,
            (_, Phase::Arming) => Phase::ConfirmArmed { deadline: confirm },
            (_, Phase::Guiding) => Phase::ConfirmGuided { deadline: confirm },
            (_, other) => other,
        }
    }

    pub(super) fn next_phase(
        &mut self,
        now: u64,
        pilot: &mut impl FnMut(u64, &Observation) -> (Decision, u32),
        out: &mut impl FnMut(Output<'_>),
    ) -> Phase {
        let phase = self.phase;
        let fail = |e| Phase::Finished(FlightEnd::Failed(e));
        let Some(vehicle) = self.vehicle else {
            return match phase {
                Phase::AwaitHeartbeat { deadline } if now >= deadline => {
                    fail(CompanionError::NoHeartbeat)
                }
                other => other,
            };
        };
        let setting_up = !matches!(phase, Phase::Flying | Phase::Finished(_))
            && !matches!(
                phase,
                Phase::HandingOver { .. }
                    | Phase::ConfirmHandOver { .. }
                    | Phase::HoldingLast { .. }
            );
        if setting_up && self.heartbeat_lost(now) {
            return fail(CompanionError::HeartbeatLost);
        }
        let flavour = vehicle.flavour;
        let target = self.config.vehicle;
        match phase {
            Phase::AwaitHeartbeat { .. } => {
                let interval_us = 1_000_000 / self.config.position_rate_hz.max(1);
                let m = autopilot::message_interval(target, LOCAL_POSITION_NED_ID, interval_us);
                self.start_command(m, false, now, out);
                Phase::RequestStream
            }
            Phase::RequestStream => match self.command_result(now, out) {
                None => phase,
                Some(Err(e)) => fail(e),
                Some(Ok(())) => Phase::AwaitPosition {
                    deadline: now + self.config.position_wait_ms,
                },
            },
            Phase::AwaitPosition { deadline } => match self.fix {
                Some(f) => {
                    self.start = [f.enu[0], f.enu[1], self.altitude_m];
                    if self.config.target_source == TargetSource::Global {
                        Phase::AwaitOrigin {
                            deadline: now + self.config.position_wait_ms.min(ORIGIN_WAIT_MS),
                            next_request: now,
                            ask_home: false,
                        }
                    } else {
                        self.advance(phase, flavour, now, out)
                    }
                }
                None if now >= deadline => fail(CompanionError::NoPosition),
                None => phase,
            },
            Phase::AwaitOrigin {
                deadline,
                next_request,
                ask_home,
            } => {
                if self.origin.is_some() {
                    if flavour == Flavour::Px4 {
                        self.stream_setpoint(Some(Stream::Hold(self.start)), now, out);
                    }
                    return self.advance(phase, flavour, now, out);
                }
                if now >= deadline {
                    return fail(CompanionError::NoOrigin);
                }
                if now < next_request {
                    return phase;
                }
                let id = if ask_home {
                    HOME_POSITION_ID
                } else {
                    GPS_GLOBAL_ORIGIN_ID
                };
                out(Output::Send(&autopilot::request_message(target, id)));
                Phase::AwaitOrigin {
                    deadline,
                    next_request: now + ORIGIN_REQUEST_MS,
                    ask_home: !ask_home,
                }
            }
            Phase::Prestream { until_vehicle_ms } => {
                self.stream_setpoint(Some(Stream::Hold(self.start)), now, out);
                if self.vehicle_now_ms(now) >= until_vehicle_ms {
                    self.advance(phase, flavour, now, out)
                } else {
                    phase
                }
            }
            Phase::Arming | Phase::Guiding | Phase::TakingOff => {
                match self.command_result(now, out) {
                    None => phase,
                    Some(Err(e)) => fail(e),
                    Some(Ok(())) => {
                        self.armed_by_us |= phase == Phase::Arming;
                        self.advance(phase, flavour, now, out)
                    }
                }
            }
            Phase::ConfirmArmed { deadline } => {
                if vehicle.armed {
                    self.advance(phase, flavour, now, out)
                } else if now >= deadline {
                    fail(CompanionError::ArmNotConfirmed)
                } else {
                    phase
                }
            }
            Phase::ConfirmGuided { deadline } => {
                if flavour.is_guided(vehicle.custom_mode) {
                    self.advance(phase, flavour, now, out)
                } else if now >= deadline {
                    fail(CompanionError::ModeNotConfirmed {
                        custom_mode: vehicle.custom_mode,
                    })
                } else {
                    phase
                }
            }
            Phase::Climbing { deadline } => {
                if !vehicle.armed {
                    fail(CompanionError::DisarmedDuringTakeoff)
                } else if !flavour.is_guided(vehicle.custom_mode) {
                    fail(CompanionError::ModeChangedDuringTakeoff(
                        vehicle.custom_mode,
                    ))
                } else if self
                    .fix
                    .is_some_and(|f| (f.enu[2] - self.altitude_m).abs() < TAKEOFF_TOLERANCE_M)
                {
                    // ArduPilot: only now, in the air, the position target.
                    self.stream_setpoint(Some(Stream::Hold(self.start)), now, out);
                    self.flight = Loop {
                        settle_until: self.vehicle_now_ms(now) + self.config.flight.settle_ms,
                        ..Loop::default()
                    };
                    Phase::Flying
                } else if now >= deadline {
                    fail(CompanionError::TakeoffTimeout {
                        wanted_m: self.altitude_m,
                        at_m: self.fix.map_or(f32::NAN, |f| f.enu[2]),
                    })
                } else {
                    phase
                }
            }
            Phase::Flying => self.fly(now, vehicle, pilot, out),
            Phase::HandingOver { mode } => match self.command_result(now, out) {
                None => phase,
                Some(Err(_)) => Phase::Finished(FlightEnd::Completed { handed_over: false }),
                Some(Ok(())) => Phase::ConfirmHandOver {
                    deadline: now + self.local_ms(self.config.confirm_ms),
                    mode,
                },
            },
            Phase::ConfirmHandOver { deadline, mode } => {
                if flavour.is_mode(vehicle.custom_mode, mode) {
                    Phase::Finished(FlightEnd::Completed { handed_over: true })
                } else if now >= deadline {
                    Phase::Finished(FlightEnd::Completed { handed_over: false })
                } else {
                    phase
                }
            }
            Phase::HoldingLast { until_vehicle_ms } => {
                if self.vehicle_now_ms(now) >= until_vehicle_ms {
                    Phase::Finished(FlightEnd::Completed { handed_over: true })
                } else {
                    phase
                }
            }
            Phase::Finished(_) => phase,
        }
    }

    /// The phase after `done`, its command sent.
    pub(super) fn advance(
        &mut self,
        done: Phase,
        flavour: Flavour,
        now: u64,
        out: &mut impl FnMut(Output<'_>),
    ) -> Phase {
        let next = self.after(done, flavour, now);
        self.begin(next, flavour, now, out);
        next
    }

    /// Sends the command a phase starts with.
    pub(super) fn begin(
        &mut self,
        phase: Phase,
        flavour: Flavour,
        now: u64,
        out: &mut impl FnMut(Output<'_>),
    ) {
        let target = self.config.vehicle;
        match phase {
            Phase::Arming => self.start_command(autopilot::arm(target, true), true, now, out),
            Phase::Guiding => self.start_command(flavour.set_guided_mode(target), false, now, out),
            Phase::TakingOff => {
                self.start_command(autopilot::takeoff(target, self.altitude_m), true, now, out)
            }
            _ => {}
        }
    }
}
