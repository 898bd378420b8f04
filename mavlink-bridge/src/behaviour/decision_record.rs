//! A companion's report of one step boundary, so the host can check its
//! decisions bit for bit: the step, the vehicle time, what the controller
//! was given and what it answered (Q-value bits, command, flags, mask), and
//! what the decision cost on the device.
//!
//! Sixteen 32-bit words travel as two `MEMORY_VECT` messages (32 bytes
//! each, MAVLink's raw debug vector): `address` holds the step's low 16
//! bits, `ver` the record format [`RECORD_VERSION`], `mavtype` the part
//! (0 or 1). A ground station shows them as raw memory; nothing flies on
//! them.

use crate::MavMessage;
use firmware_core::action::ACTION_COUNT;
use firmware_core::controller::{Decision, HoldReason, Observation};
use firmware_core::safety::Command;
use mavlink::dialects::common::MEMORY_VECT_DATA;

/// Format of the record (`MEMORY_VECT.ver`).
pub const RECORD_VERSION: u8 = 1;
/// Words in a record.
pub const RECORD_WORDS: usize = 16;
/// Words per `MEMORY_VECT`.
const PART_WORDS: usize = 8;
/// The flag of a hold for a target outside the world.
pub const OUTSIDE_WORLD_FLAG: u8 = 1 << 4;
/// The command word of a Hold.
const HOLD_CODE: u32 = 6;

/// What happened at a boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoundaryKind {
    /// The controller decided.
    Decided = 0,
    /// No fresh position: held at the last report.
    StaleTelemetry = 1,
    /// No target report for the loss time: held.
    TargetLost = 2,
    /// The last boundary: nothing more to fly.
    Last = 3,
}

impl BoundaryKind {
    fn of(code: u32) -> Option<Self> {
        Some(match code {
            0 => Self::Decided,
            1 => Self::StaleTelemetry,
            2 => Self::TargetLost,
            3 => Self::Last,
            _ => return None,
        })
    }
}

/// One boundary, as the companion reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecisionRecord {
    /// Step index.
    pub step: u32,
    /// Vehicle time of the fix decided on, ms (low 32 bits).
    pub time_ms: u32,
    /// What happened.
    pub kind: BoundaryKind,
    /// The observation given to the controller (or the hold position).
    pub observation: Observation,
    /// The answer (Q-values NaN when none ran).
    pub q: [f32; ACTION_COUNT],
    /// Action index, or 6 for Hold (`None`: nothing commanded).
    pub command: Option<u8>,
    /// Bit 0 target visible, bit 1 exploring, bit 2 escaping, bit 3
    /// recovering, bit 4 held for a target outside the world.
    pub flags: u8,
    /// The safety filter's mask.
    pub mask: u8,
    /// What the decision cost on the device (instructions; 0 if unmeasured).
    pub cost: u32,
}

impl DecisionRecord {
    /// The record of a decision.
    pub fn decided(
        step: u32,
        time_ms: u64,
        observation: &Observation,
        d: &Decision,
        cost: u32,
    ) -> Self {
        Self {
            step,
            time_ms: time_ms as u32,
            kind: BoundaryKind::Decided,
            observation: *observation,
            q: d.q,
            command: Some(command_code(d.command) as u8),
            flags: u8::from(d.target_visible)
                | u8::from(d.exploring) << 1
                | u8::from(d.escaping) << 2
                | u8::from(d.recovering) << 3
                | if d.hold_reason == Some(HoldReason::TargetOutsideWorld) {
                    OUTSIDE_WORLD_FLAG
                } else {
                    0
                },
            mask: d.mask.bits(),
            cost,
        }
    }

    /// The words of the record.
    pub fn words(&self) -> [u32; RECORD_WORDS] {
        let o = &self.observation;
        let (present, [tx, ty]) = match o.target {
            Some(t) => (1, t),
            None => (0, [0.0; 2]),
        };
        let command = self.command.map_or(0xFF, u32::from);
        let packed = self.kind as u32
            | command << 8
            | u32::from(self.flags) << 16
            | u32::from(self.mask) << 24;
        let [q0, q1, q2, q3, q4, q5] = self.q.map(f32::to_bits);
        let [ux, uy, uz] = o.uav.map(f32::to_bits);
        [
            self.step,
            self.time_ms,
            packed,
            ux,
            uy,
            uz,
            present,
            tx.to_bits(),
            ty.to_bits(),
            q0,
            q1,
            q2,
            q3,
            q4,
            q5,
            self.cost,
        ]
    }

    /// The record of its words (`None`: not a record of this format).
    pub fn from_words(w: &[u32; RECORD_WORDS]) -> Option<Self> {
        let [step, time_ms, packed, ux, uy, uz, present, tx, ty, q0, q1, q2, q3, q4, q5, cost] = *w;
        let command = match (packed >> 8) & 0xFF {
            0xFF => None,
            c if c <= HOLD_CODE => Some(c as u8),
            _ => return None,
        };
        Some(Self {
            step,
            time_ms,
            kind: BoundaryKind::of(packed & 0xFF)?,
            observation: Observation {
                uav: [f32::from_bits(ux), f32::from_bits(uy), f32::from_bits(uz)],
                target: (present != 0).then(|| [f32::from_bits(tx), f32::from_bits(ty)]),
            },
            q: [q0, q1, q2, q3, q4, q5].map(f32::from_bits),
            command,
            flags: ((packed >> 16) & 0xFF) as u8,
            mask: (packed >> 24) as u8,
            cost,
        })
    }

    /// The two `MEMORY_VECT` messages that carry it.
    pub fn messages(&self) -> [MavMessage; 2] {
        let words = self.words();
        [0u8, 1].map(|part| {
            let mut value = [0i8; 32];
            let start = usize::from(part) * PART_WORDS;
            for (bytes, word) in value.chunks_exact_mut(4).zip(words.iter().skip(start)) {
                for (b, w) in bytes.iter_mut().zip(word.to_le_bytes()) {
                    *b = w as i8;
                }
            }
            MavMessage::MEMORY_VECT(MEMORY_VECT_DATA {
                address: self.step as u16,
                ver: RECORD_VERSION,
                mavtype: part,
                value,
            })
        })
    }
}

/// The command word of a command (action index, 6 for Hold).
pub fn command_code(command: Command) -> u32 {
    match command {
        Command::Move(a) => a.index() as u32,
        Command::Hold => HOLD_CODE,
    }
}

/// Puts records back together from `MEMORY_VECT` messages (a part 0, then
/// the part 1 of the same step).
#[derive(Clone, Debug, Default)]
pub struct RecordAssembler {
    first: Option<(u16, [u32; PART_WORDS])>,
    /// Parts that did not pair up (lost or reordered frames).
    pub orphans: u64,
}

impl RecordAssembler {
    /// Takes one message; returns a record when one is complete.
    pub fn push(&mut self, message: &MavMessage) -> Option<DecisionRecord> {
        let MavMessage::MEMORY_VECT(m) = message else {
            return None;
        };
        if m.ver != RECORD_VERSION {
            return None;
        }
        let mut half = [0u32; PART_WORDS];
        for (w, b) in half.iter_mut().zip(m.value.chunks_exact(4)) {
            let mut le = [0u8; 4];
            for (d, s) in le.iter_mut().zip(b) {
                *d = *s as u8;
            }
            *w = u32::from_le_bytes(le);
        }
        match (m.mavtype, self.first.take()) {
            (0, previous) => {
                self.orphans += u64::from(previous.is_some());
                self.first = Some((m.address, half));
                None
            }
            (1, Some((address, first))) if address == m.address => {
                let mut words = [0u32; RECORD_WORDS];
                for (slot, w) in words.iter_mut().zip(first.iter().chain(half.iter())) {
                    *slot = *w;
                }
                let record = DecisionRecord::from_words(&words);
                self.orphans += u64::from(record.is_none());
                record
            }
            (_, previous) => {
                self.orphans += 1 + u64::from(previous.is_some());
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> DecisionRecord {
        DecisionRecord {
            step: 70_001,
            time_ms: 123_456,
            kind: BoundaryKind::Decided,
            observation: Observation {
                uav: [1.5, -2.25, 20.0],
                target: Some([f32::MIN_POSITIVE, -0.0]),
            },
            q: [0.1, -3.0, f32::NAN, 7.0, 1e-30, -0.0],
            command: Some(3),
            flags: 0b101,
            mask: 0b11_1011,
            cost: 987_654,
        }
    }

    #[test]
    fn a_record_survives_two_memory_vects_bit_for_bit() {
        let r = record();
        let mut assembler = RecordAssembler::default();
        let [a, b] = r.messages();
        assert_eq!(assembler.push(&a), None);
        let back = assembler.push(&b).unwrap();
        assert_eq!(back.words(), r.words());
        assert_eq!(back.q[2].to_bits(), r.q[2].to_bits());
        assert_eq!(
            back.observation.target.unwrap()[1].to_bits(),
            (-0.0f32).to_bits()
        );
        assert_eq!(assembler.orphans, 0);
    }

    #[test]
    fn lost_parts_are_counted_not_glued_to_the_wrong_step() {
        let r = record();
        let mut later = r;
        later.step += 1;
        let [a, _] = r.messages();
        let [c, d] = later.messages();
        let mut assembler = RecordAssembler::default();
        assert_eq!(assembler.push(&a), None);
        assert_eq!(assembler.push(&c), None);
        assert_eq!(assembler.push(&d).unwrap().step, later.step);
        assert_eq!(assembler.orphans, 1);
        // A part 1 alone.
        assert_eq!(assembler.push(&d), None);
        assert_eq!(assembler.orphans, 2);
    }

    #[test]
    fn foreign_words_are_refused() {
        let mut w = record().words();
        w[2] = 9; // no such boundary kind
        assert_eq!(DecisionRecord::from_words(&w), None);
        let mut w = record().words();
        w[2] = 7 << 8; // no such command
        assert_eq!(DecisionRecord::from_words(&w), None);
    }
}
