//! MAVLink frames on the wire: building MAVLink 2 frames, and a byte-at-a-time
//! deframer that accepts MAVLink 1 and 2 and *counts* what it drops (bad CRC,
//! unknown message, malformed) instead of hiding it, so supervision can tell a
//! noisy link from a quiet one.
//!
//! Frame layouts (<https://mavlink.io/en/guide/serialization.html>):
//! v1 `FE len seq sys comp msgid payload crc16`,
//! v2 `FD len incompat compat seq sys comp msgid[3] payload crc16 [signature 13]`.
//! The CRC is X.25 over everything after the start byte plus the message's
//! CRC_EXTRA.

use crate::MavMessage;
use mavlink::{calculate_crc, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

/// Largest frame: MAVLink 2 header (10) + payload (255) + CRC (2) + signature (13).
pub const MAX_FRAME_LEN: usize = 280;
const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const HEADER_V1: usize = 6;
const HEADER_V2: usize = 10;
const CRC_LEN: usize = 2;
const SIGNATURE_LEN: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;

/// Writes `message` from `header` as a MAVLink 2 frame into `out`; returns
/// the frame's length.
pub fn encode(header: MavHeader, message: &MavMessage, out: &mut [u8; MAX_FRAME_LEN]) -> usize {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, message);
    let bytes = raw.raw_bytes();
    let n = bytes.len().min(MAX_FRAME_LEN);
    if let (Some(dst), Some(src)) = (out.get_mut(..n), bytes.get(..n)) {
        dst.copy_from_slice(src);
    }
    n
}

/// A decoded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Sender and sequence.
    pub header: MavHeader,
    /// The message.
    pub message: MavMessage,
}

/// Why a frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireError {
    /// The checksum does not match (corruption, or a message definition we
    /// disagree on).
    BadCrc {
        /// Message id from the header.
        message_id: u32,
    },
    /// The CRC was fine but the message is not in the common set, or its
    /// payload did not parse.
    Unparsable {
        /// Message id from the header.
        message_id: u32,
    },
    /// Incompatibility flags this deframer does not know, or a frame cut short
    /// at the end of a datagram.
    Malformed,
}

/// What the deframer has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WireStats {
    /// Frames decoded.
    pub frames: u64,
    /// Frames dropped for a bad CRC.
    pub bad_crc: u64,
    /// Frames dropped as unparsable.
    pub unparsable: u64,
    /// Frames dropped as malformed.
    pub malformed: u64,
    /// Bytes skipped while hunting for a start byte.
    pub skipped_bytes: u64,
}

impl WireStats {
    /// All dropped frames.
    pub fn dropped(&self) -> u64 {
        self.bad_crc + self.unparsable + self.malformed
    }
}

/// Reassembles frames from a byte stream (serial, TCP) or datagrams (UDP).
#[derive(Clone, Debug)]
pub struct Deframer {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    stats: WireStats,
}

impl Default for Deframer {
    fn default() -> Self {
        Self::new()
    }
}

impl Deframer {
    /// An empty deframer.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            stats: WireStats {
                frames: 0,
                bad_crc: 0,
                unparsable: 0,
                malformed: 0,
                skipped_bytes: 0,
            },
        }
    }

    /// Counts so far.
    pub fn stats(&self) -> WireStats {
        self.stats
    }

    /// Feeds one byte; returns a frame (or why one was dropped) when one ends.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, WireError>> {
        if self.len == 0 && byte != STX_V1 && byte != STX_V2 {
            self.stats.skipped_bytes += 1;
            return None;
        }
        if let Some(slot) = self.buf.get_mut(self.len) {
            *slot = byte;
            self.len += 1;
        } else {
            self.len = 0;
            return Some(self.count(Err(WireError::Malformed)));
        }
        let expected = self.expected_len()?;
        match expected {
            Err(e) => {
                self.len = 0;
                Some(self.count(Err(e)))
            }
            Ok(total) if self.len >= total => {
                let result = self.decode();
                self.len = 0;
                Some(self.count(result))
            }
            Ok(_) => None,
        }
    }

    /// Ends a datagram: a frame cut short by its end is dropped as malformed.
    pub fn end_of_datagram(&mut self) -> Option<WireError> {
        if self.len == 0 {
            return None;
        }
        self.len = 0;
        self.stats.malformed += 1;
        Some(WireError::Malformed)
    }

    fn count(&mut self, result: Result<Frame, WireError>) -> Result<Frame, WireError> {
        match &result {
            Ok(_) => self.stats.frames += 1,
            Err(WireError::BadCrc { .. }) => self.stats.bad_crc += 1,
            Err(WireError::Unparsable { .. }) => self.stats.unparsable += 1,
            Err(WireError::Malformed) => self.stats.malformed += 1,
        }
        result
    }

    fn byte(&self, i: usize) -> u8 {
        self.buf.get(i).copied().unwrap_or(0)
    }

    /// The whole frame's length once the header says it, `None` before.
    fn expected_len(&self) -> Option<Result<usize, WireError>> {
        let payload = usize::from(self.byte(1));
        match self.byte(0) {
            STX_V1 if self.len >= HEADER_V1 => Some(Ok(HEADER_V1 + payload + CRC_LEN)),
            STX_V2 if self.len >= 3 => {
                let flags = self.byte(2);
                if flags & !IFLAG_SIGNED != 0 {
                    return Some(Err(WireError::Malformed));
                }
                let signature = if flags & IFLAG_SIGNED != 0 {
                    SIGNATURE_LEN
                } else {
                    0
                };
                Some(Ok(HEADER_V2 + payload + CRC_LEN + signature))
            }
            _ => None,
        }
    }

    fn decode(&self) -> Result<Frame, WireError> {
        let v2 = self.byte(0) == STX_V2;
        let (header_len, version) = if v2 {
            (HEADER_V2, MavlinkVersion::V2)
        } else {
            (HEADER_V1, MavlinkVersion::V1)
        };
        let payload_len = usize::from(self.byte(1));
        let (sequence, system, component, message_id) = if v2 {
            let id = u32::from_le_bytes([self.byte(7), self.byte(8), self.byte(9), 0]);
            (self.byte(4), self.byte(5), self.byte(6), id)
        } else {
            (
                self.byte(2),
                self.byte(3),
                self.byte(4),
                u32::from(self.byte(5)),
            )
        };
        let crc_at = header_len + payload_len;
        let covered = self.buf.get(1..crc_at).ok_or(WireError::Malformed)?;
        let sent = u16::from_le_bytes([self.byte(crc_at), self.byte(crc_at + 1)]);
        if calculate_crc(covered, MavMessage::extra_crc(message_id)) != sent {
            return Err(WireError::BadCrc { message_id });
        }
        let payload = self
            .buf
            .get(header_len..crc_at)
            .ok_or(WireError::Malformed)?;
        let message = MavMessage::parse(version, message_id, payload)
            .map_err(|_| WireError::Unparsable { message_id })?;
        Ok(Frame {
            header: MavHeader {
                system_id: u32::from(system),
                component_id: component,
                sequence,
            },
            message,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
    use proptest::prelude::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn frame_bytes(seq: u8) -> ([u8; MAX_FRAME_LEN], usize) {
        let mut out = [0; MAX_FRAME_LEN];
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        };
        let n = encode(header, &heartbeat(), &mut out);
        (out, n)
    }

    fn feed(d: &mut Deframer, bytes: &[u8]) -> Vec<Result<Frame, WireError>> {
        bytes.iter().filter_map(|&b| d.push(b)).collect()
    }

    #[test]
    fn a_frame_round_trips_with_garbage_around_it() {
        let (bytes, n) = frame_bytes(7);
        let mut stream = vec![0x00, 0x55, 0x13];
        stream.extend_from_slice(&bytes[..n]);
        stream.extend_from_slice(&bytes[..n]);
        let mut d = Deframer::new();
        let out = feed(&mut d, &stream);
        assert_eq!(out.len(), 2);
        let frame = out[0].clone().unwrap();
        assert_eq!(frame.message, heartbeat());
        assert_eq!(frame.header.sequence, 7);
        assert_eq!(d.stats().frames, 2);
        assert_eq!(d.stats().skipped_bytes, 3);
    }

    #[test]
    fn a_flipped_payload_bit_is_a_counted_bad_crc() {
        let (mut bytes, n) = frame_bytes(1);
        bytes[HEADER_V2 + 1] ^= 0x04;
        let mut d = Deframer::new();
        let out = feed(&mut d, &bytes[..n]);
        assert_eq!(out, vec![Err(WireError::BadCrc { message_id: 0 })]);
        assert_eq!(d.stats().bad_crc, 1);
        // The next good frame still decodes.
        let (good, n) = frame_bytes(2);
        assert!(feed(&mut d, &good[..n])[0].is_ok());
    }

    #[test]
    fn a_datagram_cut_short_is_malformed() {
        let (bytes, n) = frame_bytes(1);
        let mut d = Deframer::new();
        assert!(feed(&mut d, &bytes[..n - 3]).is_empty());
        assert_eq!(d.end_of_datagram(), Some(WireError::Malformed));
        assert_eq!(d.stats().malformed, 1);
    }

    #[test]
    fn unknown_incompatibility_flags_are_refused() {
        let (mut bytes, n) = frame_bytes(1);
        bytes[2] = 0x80;
        let mut d = Deframer::new();
        assert_eq!(feed(&mut d, &bytes[..n]), vec![Err(WireError::Malformed)]);
    }

    proptest! {
        /// Any bytes: no panic, and every frame reported is either decoded
        /// or counted.
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let mut d = Deframer::new();
            let out = feed(&mut d, &bytes);
            let s = d.stats();
            prop_assert_eq!(out.len() as u64, s.frames + s.dropped());
        }
    }
}
