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
use mavlink::{calculate_crc, MavHeader, MavlinkVersion, Message};

/// Largest frame: MAVLink 2 header (10) + payload (255) + CRC (2) + signature (13).
pub const MAX_FRAME_LEN: usize = 280;
const STX_V1: u8 = 0xFE;
pub(crate) const STX_V2: u8 = 0xFD;
const HEADER_V1: usize = 6;
pub(crate) const HEADER_V2: usize = 10;
pub(crate) const CRC_LEN: usize = 2;
pub(crate) const SIGNATURE_LEN: usize = 13;
pub(crate) const IFLAG_SIGNED: u8 = 0x01;

/// Largest MAVLink payload.
const MAX_PAYLOAD_LEN: usize = 255;

/// The messages a companion reads and sends: with the `companion-subset`
/// feature only these are decoded and encoded, so the image links their
/// code alone (the common dialect's parser and serialisers are ~170 KB of
/// flash).
#[cfg(feature = "companion-subset")]
macro_rules! companion_messages {
    ($m:ident) => {
        $m!(
            HEARTBEAT => HEARTBEAT_DATA,
            LOCAL_POSITION_NED => LOCAL_POSITION_NED_DATA,
            COMMAND_ACK => COMMAND_ACK_DATA,
            COMMAND_LONG => COMMAND_LONG_DATA,
            GPS_GLOBAL_ORIGIN => GPS_GLOBAL_ORIGIN_DATA,
            HOME_POSITION => HOME_POSITION_DATA,
            GLOBAL_POSITION_INT => GLOBAL_POSITION_INT_DATA,
            FOLLOW_TARGET => FOLLOW_TARGET_DATA,
            SET_POSITION_TARGET_LOCAL_NED => SET_POSITION_TARGET_LOCAL_NED_DATA,
            MEMORY_VECT => MEMORY_VECT_DATA
        )
    };
}

/// A payload as a message (`None`: not one this build reads).
#[cfg(not(feature = "companion-subset"))]
fn read(
    version: MavlinkVersion,
    id: u32,
    payload: &[u8],
) -> Result<Option<MavMessage>, mavlink::error::ParserError> {
    MavMessage::parse(version, id, payload).map(Some)
}

#[cfg(feature = "companion-subset")]
fn read(
    version: MavlinkVersion,
    id: u32,
    payload: &[u8],
) -> Result<Option<MavMessage>, mavlink::error::ParserError> {
    use mavlink::dialects::common::*;
    use mavlink::MessageData;
    macro_rules! by_id {
        ($($variant:ident => $data:ident),*) => {
            $(if id == <$data as MessageData>::ID {
                return $data::deser(version, payload).map(|d| Some(MavMessage::$variant(d)));
            })*
        };
    }
    companion_messages!(by_id);
    Ok(None)
}

/// A message's MAVLink 2 payload in `out`; its length (`None`: not one
/// this build sends).
#[cfg(not(feature = "companion-subset"))]
fn write(message: &MavMessage, out: &mut [u8; MAX_PAYLOAD_LEN]) -> Option<usize> {
    Some(message.ser(MavlinkVersion::V2, out))
}

#[cfg(feature = "companion-subset")]
fn write(message: &MavMessage, out: &mut [u8; MAX_PAYLOAD_LEN]) -> Option<usize> {
    use mavlink::MessageData;
    macro_rules! by_variant {
        ($($variant:ident => $data:ident),*) => {
            match message {
                $(MavMessage::$variant(d) => Some(d.ser(MavlinkVersion::V2, out)),)*
                _ => None,
            }
        };
    }
    companion_messages!(by_variant)
}

/// Writes `message` from `header` as a MAVLink 2 frame into `out`; returns
/// the frame's length (0 for a system id above 255, which needs the 32-bit
/// id extension this bridge never sends).
///
/// Framed here rather than by the `mavlink` crate's `MAVLinkV2MessageRaw`,
/// whose slicing by the serialised length leaves panic paths in a no_std
/// image; the bytes are the same (tested).
pub fn encode(header: MavHeader, message: &MavMessage, out: &mut [u8; MAX_FRAME_LEN]) -> usize {
    encode_flagged(header, message, 0, out)
}

/// As [`encode`], with the incompatibility flags `incompat` in the header
/// (covered by the CRC): `IFLAG_SIGNED` for a frame the signer completes.
pub(crate) fn encode_flagged(
    header: MavHeader,
    message: &MavMessage,
    incompat: u8,
    out: &mut [u8; MAX_FRAME_LEN],
) -> usize {
    let Ok(system) = u8::try_from(header.system_id) else {
        return 0;
    };
    let mut payload = [0u8; MAX_PAYLOAD_LEN];
    let Some(len) = write(message, &mut payload) else {
        return 0;
    };
    let len = len.min(MAX_PAYLOAD_LEN);
    let id = message.message_id().to_le_bytes();
    let head = [
        STX_V2,
        len as u8,
        incompat,
        0,
        header.sequence,
        system,
        header.component_id,
        id[0],
        id[1],
        id[2],
    ];
    let crc_at = HEADER_V2 + len;
    let (Some(h), Some(p)) = (out.get_mut(..HEADER_V2), payload.get(..len)) else {
        return 0;
    };
    h.copy_from_slice(&head);
    if let Some(dst) = out.get_mut(HEADER_V2..crc_at) {
        dst.copy_from_slice(p);
    }
    let crc = out.get(1..crc_at).map_or(0, |covered| {
        calculate_crc(covered, MavMessage::extra_crc(message.message_id()))
    });
    if let Some(dst) = out.get_mut(crc_at..crc_at + CRC_LEN) {
        dst.copy_from_slice(&crc.to_le_bytes());
    }
    crc_at + CRC_LEN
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
    /// A good frame of a message this build does not read (the
    /// `companion-subset` feature reads only the companion's messages).
    NotRead {
        /// Message id from the header.
        message_id: u32,
    },
    /// The caller refused the frame from its header and bytes (route,
    /// signature) before its payload was decoded; the caller counts it.
    Refused,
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
    /// Good frames of messages this build does not read (not dropped:
    /// nothing was wrong with them).
    pub not_read: u64,
}

impl WireStats {
    /// All dropped frames.
    pub fn dropped(&self) -> u64 {
        self.bad_crc + self.unparsable + self.malformed
    }
}

/// Reassembles frames from a byte stream (serial, TCP) or datagrams (UDP).
///
/// After a bad CRC, an impossible length or unknown flags it scans again from
/// the byte after the failed start marker, as the MAVLink spec's parsers do:
/// a corrupted length byte costs that frame only, not the frames it seemed
/// to swallow. Feeding one byte may complete several frames, so callers take
/// results with [`Deframer::next`] until it returns `None`.
#[derive(Clone, Debug)]
pub struct Deframer {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    /// The last frame decoded, as it was on the wire (for signature checks
    /// and telemetry logs).
    last: [u8; MAX_FRAME_LEN],
    last_len: usize,
    stats: WireStats,
}

impl Default for Deframer {
    fn default() -> Self {
        Self::new()
    }
}

/// What the front of the buffer holds.
enum Front {
    /// Not enough bytes to tell.
    Incomplete,
    /// A complete frame of this many bytes (CRC not yet checked).
    Complete(usize),
    /// The start marker is followed by an impossible header.
    Impossible,
}

impl Deframer {
    /// An empty deframer.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            last: [0; MAX_FRAME_LEN],
            last_len: 0,
            stats: WireStats {
                frames: 0,
                bad_crc: 0,
                unparsable: 0,
                malformed: 0,
                skipped_bytes: 0,
                not_read: 0,
            },
        }
    }

    /// Counts so far.
    pub fn stats(&self) -> WireStats {
        self.stats
    }

    /// The bytes of the frame [`Deframer::next`] last returned.
    pub fn last_frame(&self) -> &[u8] {
        self.last.get(..self.last_len).unwrap_or_default()
    }

    /// Feeds one byte; returns the first frame (or why one was dropped) it
    /// completes. More may be waiting: take them with [`Deframer::next`].
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, WireError>> {
        self.feed(byte);
        self.next()
    }

    /// Feeds one byte without looking for a frame: take them with
    /// [`Deframer::next`] or [`Deframer::next_admitted`].
    pub fn feed(&mut self, byte: u8) {
        if self.len == self.buf.len() {
            // The caller did not drain: the oldest byte cannot start a frame
            // any more (every frame fits the buffer).
            self.discard(1);
            self.stats.skipped_bytes += 1;
        }
        if let Some(slot) = self.buf.get_mut(self.len) {
            *slot = byte;
            self.len += 1;
        }
    }

    /// The next frame (or drop) that the bytes fed so far complete.
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> Option<Result<Frame, WireError>> {
        self.next_admitted(&mut |_, _| true)
    }

    /// As [`Deframer::next`], but a frame whose checksum holds is decoded
    /// only if `admit` accepts its header and its bytes (as on the wire,
    /// signature included): a flood of refused frames costs a checksum
    /// each, never a payload decode.
    pub fn next_admitted(
        &mut self,
        admit: &mut impl FnMut(&MavHeader, &[u8]) -> bool,
    ) -> Option<Result<Frame, WireError>> {
        self.skip_to_start_marker();
        if self.len == 0 {
            return None;
        }
        match self.front() {
            Front::Incomplete => None,
            Front::Impossible => {
                self.discard(1);
                Some(self.count(Err(WireError::Malformed)))
            }
            Front::Complete(total) => {
                let result = self.check().and_then(|intact| {
                    if admit(&intact.header, self.buf.get(..total).unwrap_or_default()) {
                        self.decode(&intact)
                    } else {
                        Err(WireError::Refused)
                    }
                });
                // A frame whose CRC holds leaves whole (read, unparsable or
                // not read: its length was right); a bad one gives up its
                // start marker only, and the scan resumes from the byte
                // after it.
                let whole = matches!(
                    result,
                    Ok(_)
                        | Err(WireError::Unparsable { .. }
                            | WireError::NotRead { .. }
                            | WireError::Refused)
                );
                if whole {
                    self.last.copy_from_slice(&self.buf);
                    self.last_len = total;
                    self.discard(total);
                } else {
                    self.discard(1);
                }
                Some(self.count(result))
            }
        }
    }

    /// Ends a datagram: bytes left over cannot complete a frame. A frame cut
    /// short is dropped as malformed and the scan resumes after its start
    /// marker; call until `None`, like [`Deframer::next`].
    pub fn end_of_datagram(
        &mut self,
        admit: &mut impl FnMut(&MavHeader, &[u8]) -> bool,
    ) -> Option<Result<Frame, WireError>> {
        if let Some(result) = self.next_admitted(admit) {
            return Some(result);
        }
        if self.len == 0 {
            return None;
        }
        self.discard(1);
        Some(self.count(Err(WireError::Malformed)))
    }

    fn skip_to_start_marker(&mut self) {
        let start = self
            .buf
            .get(..self.len)
            .and_then(|b| b.iter().position(|&x| x == STX_V1 || x == STX_V2))
            .unwrap_or(self.len);
        if start > 0 {
            self.stats.skipped_bytes += start as u64;
            self.discard(start);
        }
    }

    fn discard(&mut self, n: usize) {
        let len = self.len.min(self.buf.len());
        let n = n.min(len);
        // Byte by byte through `get`: a `copy_within` range check here
        // survived the optimiser in one inlining and broke the companion
        // image's no-panic proof (at most 280 bytes either way).
        for i in 0..len - n {
            let b = self.buf.get(i + n).copied().unwrap_or(0);
            if let Some(slot) = self.buf.get_mut(i) {
                *slot = b;
            }
        }
        self.len = len - n;
    }

    fn count(&mut self, result: Result<Frame, WireError>) -> Result<Frame, WireError> {
        match &result {
            Ok(_) => self.stats.frames += 1,
            Err(WireError::BadCrc { .. }) => self.stats.bad_crc += 1,
            Err(WireError::Unparsable { .. }) => self.stats.unparsable += 1,
            Err(WireError::Malformed) => self.stats.malformed += 1,
            Err(WireError::NotRead { .. }) => self.stats.not_read += 1,
            Err(WireError::Refused) => {}
        }
        result
    }

    fn byte(&self, i: usize) -> u8 {
        self.buf.get(i).copied().unwrap_or(0)
    }

    /// The front frame's length once its header says it.
    fn front(&self) -> Front {
        let payload = usize::from(self.byte(1));
        let total = match self.byte(0) {
            STX_V1 if self.len >= HEADER_V1 => HEADER_V1 + payload + CRC_LEN,
            STX_V2 if self.len >= 3 => {
                let flags = self.byte(2);
                if flags & !IFLAG_SIGNED != 0 {
                    return Front::Impossible;
                }
                let signature = if flags & IFLAG_SIGNED != 0 {
                    SIGNATURE_LEN
                } else {
                    0
                };
                HEADER_V2 + payload + CRC_LEN + signature
            }
            _ => return Front::Incomplete,
        };
        if self.len >= total {
            Front::Complete(total)
        } else {
            Front::Incomplete
        }
    }

    /// The front frame's header, once its checksum holds.
    fn check(&self) -> Result<Intact, WireError> {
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
        Ok(Intact {
            header: MavHeader {
                system_id: u32::from(system),
                component_id: component,
                sequence,
            },
            version,
            message_id,
            payload: header_len..crc_at,
        })
    }

    /// The front frame's message.
    fn decode(&self, intact: &Intact) -> Result<Frame, WireError> {
        let message_id = intact.message_id;
        let payload = self
            .buf
            .get(intact.payload.clone())
            .ok_or(WireError::Malformed)?;
        let message = read(intact.version, message_id, payload)
            .map_err(|_| WireError::Unparsable { message_id })?
            .ok_or(WireError::NotRead { message_id })?;
        Ok(Frame {
            header: intact.header,
            message,
        })
    }
}

/// A frame whose checksum holds, before its payload is decoded.
struct Intact {
    header: MavHeader,
    version: MavlinkVersion,
    message_id: u32,
    payload: core::ops::Range<usize>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
    use proptest::prelude::*;

    /// The `mavlink` crate's own MAVLink 2 framing, for comparison.
    fn crate_frame(header: MavHeader, message: &MavMessage) -> Vec<u8> {
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, message);
        raw.raw_bytes().to_vec()
    }

    proptest! {
        /// Our framing is the crate's, byte for byte, trailing-zero
        /// truncation of MAVLink 2 included.
        #[test]
        fn encode_frames_as_the_mavlink_crate_does(
            x in any::<f32>(), z in prop_oneof![Just(0.0f32), any::<f32>()],
            seq in any::<u8>(), sys in 1u8..=255, comp in any::<u8>(), bytes in any::<[i8; 32]>(),
        ) {
            let header = MavHeader { system_id: u32::from(sys), component_id: comp, sequence: seq };
            let messages = [
                heartbeat(),
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                    mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA {
                        time_boot_ms: 1234, target_system: 1, target_component: 1, x, z,
                        ..Default::default()
                    },
                ),
                MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
                    target_system: sys, target_component: 1, param1: 1.0,
                    command: mavlink::dialects::common::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    ..Default::default()
                }),
                MavMessage::MEMORY_VECT(mavlink::dialects::common::MEMORY_VECT_DATA {
                    address: 7, ver: 1, mavtype: 0, value: bytes,
                }),
            ];
            for m in &messages {
                let mut out = [0u8; MAX_FRAME_LEN];
                let n = encode(header, m, &mut out);
                let theirs = crate_frame(header, m);
                prop_assert_eq!(&out[..n], theirs.as_slice());
            }
        }
    }

    /// With the companion's subset, a good frame of another message is
    /// counted as not read — not dropped, not decoded.
    #[cfg(feature = "companion-subset")]
    #[test]
    fn the_companion_subset_reads_its_messages_and_counts_the_others() {
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let attitude = MavMessage::ATTITUDE(mavlink::dialects::common::ATTITUDE_DATA::default());
        let mut out = [0u8; MAX_FRAME_LEN];
        assert_eq!(
            encode(header, &attitude, &mut out),
            0,
            "not one the companion sends"
        );
        let mut d = Deframer::new();
        let mut results = Vec::new();
        for b in crate_frame(header, &attitude)
            .into_iter()
            .chain(crate_frame(header, &heartbeat()))
        {
            results.extend(d.push(b));
            while let Some(r) = d.next() {
                results.push(r);
            }
        }
        assert_eq!(results.len(), 2);
        assert!(matches!(
            results[0],
            Err(WireError::NotRead { message_id: 30 })
        ));
        assert_eq!(
            results[1].as_ref().map(|f| f.message.clone()),
            Ok(heartbeat())
        );
        let stats = d.stats();
        assert_eq!((stats.frames, stats.not_read, stats.dropped()), (1, 1, 0));
    }

    /// A good frame that is not read leaves whole: start markers in its
    /// payload are not scanned as frames (they were: 30 drops in a 500 s
    /// PIL flight, from GPS_RAW_INT).
    #[cfg(feature = "companion-subset")]
    #[test]
    fn a_frame_not_read_is_not_rescanned() {
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let marked = MavMessage::ATTITUDE(mavlink::dialects::common::ATTITUDE_DATA {
            roll: f32::from_le_bytes([0xFD, 0x09, 0x00, 0xFD]),
            pitch: f32::from_le_bytes([0xFE, 0x05, 0xFD, 0x01]),
            ..Default::default()
        });
        let mut d = Deframer::new();
        let mut results = Vec::new();
        let bytes = crate_frame(header, &marked)
            .into_iter()
            .chain(crate_frame(header, &heartbeat()))
            .chain(crate_frame(header, &heartbeat()));
        for b in bytes {
            results.extend(d.push(b));
            while let Some(r) = d.next() {
                results.push(r);
            }
        }
        assert_eq!(results.len(), 3, "{results:?}");
        assert!(results[1..]
            .iter()
            .all(|r| r.as_ref().map(|f| f.message.clone()) == Ok(heartbeat())));
        assert_eq!((d.stats().not_read, d.stats().dropped()), (1, 0));
    }

    #[test]
    fn a_32_bit_system_id_is_not_framed() {
        let header = MavHeader {
            system_id: 256,
            component_id: 1,
            sequence: 0,
        };
        assert_eq!(encode(header, &heartbeat(), &mut [0; MAX_FRAME_LEN]), 0);
    }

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
        let mut out = Vec::new();
        for &b in bytes {
            out.extend(d.push(b));
            while let Some(r) = d.next() {
                out.push(r);
            }
        }
        out
    }

    fn finish(d: &mut Deframer) -> Vec<Result<Frame, WireError>> {
        std::iter::from_fn(|| d.end_of_datagram(&mut |_, _| true)).collect()
    }

    /// `count` heartbeats with sequence numbers 0, 1, …, back to back.
    fn stream_of(count: u8) -> (Vec<u8>, Vec<usize>) {
        let mut stream = Vec::new();
        let mut starts = Vec::new();
        for seq in 0..count {
            let (bytes, n) = frame_bytes(seq);
            starts.push(stream.len());
            stream.extend_from_slice(&bytes[..n]);
        }
        (stream, starts)
    }

    fn sequences(out: &[Result<Frame, WireError>]) -> Vec<u8> {
        out.iter()
            .filter_map(|r| r.as_ref().ok())
            .map(|f| f.header.sequence)
            .collect()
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
        assert_eq!(d.last_frame(), &bytes[..n]);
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
        assert_eq!(finish(&mut d), vec![Err(WireError::Malformed)]);
        assert_eq!(d.stats().malformed, 1);
    }

    #[test]
    fn unknown_incompatibility_flags_are_refused() {
        let (mut bytes, n) = frame_bytes(1);
        bytes[2] = 0x80;
        let mut d = Deframer::new();
        let out = feed(&mut d, &bytes[..n]);
        assert_eq!(out.first(), Some(&Err(WireError::Malformed)));
        assert!(out.iter().all(|r| r.is_err()), "{out:?}");
    }

    #[test]
    fn a_length_byte_grown_by_corruption_costs_only_its_own_frame() {
        let (mut stream, starts) = stream_of(5);
        // Frame 1 now claims 255 bytes of payload: it swallows frames 2..4
        // until its CRC fails, then the scan resumes after its start marker.
        stream[starts[1] + 1] = 0xFF;
        let mut d = Deframer::new();
        let mut out = feed(&mut d, &stream);
        out.extend(finish(&mut d));
        assert_eq!(sequences(&out), vec![0, 2, 3, 4]);
    }

    #[test]
    fn a_datagram_whose_first_frame_is_cut_still_yields_the_rest() {
        let (stream, starts) = stream_of(3);
        // The first frame loses its last byte; the two after it are whole.
        let mut datagram = stream[..starts[1] - 1].to_vec();
        datagram.extend_from_slice(&stream[starts[1]..]);
        let mut d = Deframer::new();
        let mut out = feed(&mut d, &datagram);
        out.extend(finish(&mut d));
        assert_eq!(sequences(&out), vec![1, 2]);
        assert_eq!(d.len, 0);
    }

    proptest! {
        /// Any bytes: no panic, and every frame reported is counted as
        /// decoded, dropped or (a good frame of a message this build does
        /// not read: random bytes pass a CRC now and then) not read.
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let mut d = Deframer::new();
            let mut out = feed(&mut d, &bytes);
            out.extend(finish(&mut d));
            let s = d.stats();
            prop_assert_eq!(out.len() as u64, s.frames + s.dropped() + s.not_read);
        }
    }

    proptest! {
        // A fixed seed: a corrupted frame passes its CRC by chance once in
        // 65 536, which would make the property below flaky, not false.
        #![proptest_config(ProptestConfig {
            cases: 2048,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x7F_DD_01),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        /// One corrupted byte anywhere in a header (length, flags, ids) or a
        /// payload loses at most the frame it is in.
        #[test]
        fn one_corrupted_byte_loses_at_most_its_frame(
            victim in 0usize..8,
            offset in 0usize..21,
            value in any::<u8>(),
        ) {
            let (mut stream, starts) = stream_of(8);
            let at = starts[victim] + offset;
            prop_assume!(stream[at] != value);
            stream[at] = value;
            let mut d = Deframer::new();
            let mut out = feed(&mut d, &stream);
            out.extend(finish(&mut d));
            let expected: Vec<u8> = (0..8u8).filter(|&s| usize::from(s) != victim).collect();
            let got: Vec<u8> = sequences(&out)
                .into_iter()
                .filter(|&s| usize::from(s) != victim)
                .collect();
            prop_assert_eq!(got, expected);
        }
    }
}
