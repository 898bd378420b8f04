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

/// Whether this build reads and sends the companion's messages only (the
/// `companion-subset` feature) rather than the whole common dialect: the
/// default of [`Deframer`]'s `SUBSET` and what [`encode`] frames. Both
/// readers are compiled into the host's tests, so one test build checks
/// the framing with each.
pub const COMPANION_SUBSET: bool = cfg!(feature = "companion-subset");

/// A payload as a message (`None`: not one the reader reads). `SUBSET` is a
/// constant, so an image built with the subset links its parsers alone.
fn read<const SUBSET: bool>(
    version: MavlinkVersion,
    id: u32,
    payload: &[u8],
) -> Result<Option<MavMessage>, mavlink::error::ParserError> {
    if !SUBSET {
        return MavMessage::parse(version, id, payload).map(Some);
    }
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
/// this reader sends).
fn write<const SUBSET: bool>(
    message: &MavMessage,
    out: &mut [u8; MAX_PAYLOAD_LEN],
) -> Option<usize> {
    if !SUBSET {
        return Some(message.ser(MavlinkVersion::V2, out));
    }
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
    encode_with::<COMPANION_SUBSET>(header, message, incompat, out)
}

/// [`encode_flagged`] with the messages of the `SUBSET` reader.
fn encode_with<const SUBSET: bool>(
    header: MavHeader,
    message: &MavMessage,
    incompat: u8,
    out: &mut [u8; MAX_FRAME_LEN],
) -> usize {
    let Ok(system) = u8::try_from(header.system_id) else {
        return 0;
    };
    let mut payload = [0u8; MAX_PAYLOAD_LEN];
    let Some(len) = write::<SUBSET>(message, &mut payload) else {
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
///
/// `SUBSET`: whether it reads the companion's messages only (a frame of
/// another is counted as not read); the build's [`COMPANION_SUBSET`] unless
/// named.
#[derive(Clone, Debug)]
pub struct Deframer<const SUBSET: bool = COMPANION_SUBSET> {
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
    /// An empty deframer reading what this build reads.
    pub const fn new() -> Self {
        Self::empty()
    }
}

impl<const SUBSET: bool> Deframer<SUBSET> {
    /// An empty deframer.
    pub const fn empty() -> Self {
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

    // Never inlined: inlined into the deframer's generic callers, the loop
    // below became a call to `memmove`, which links compiler_builtins'
    // 1.5 KB one into the companion image.
    #[inline(never)]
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
        let message = read::<SUBSET>(intact.version, message_id, payload)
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

/// The tests with the whole dialect's reader.
#[cfg(test)]
mod whole_dialect_tests {
    const SUBSET: bool = false;
    include!("wire_tests.rs");
}

/// The same tests with the companion's subset.
#[cfg(test)]
mod companion_subset_tests {
    const SUBSET: bool = true;
    include!("wire_tests.rs");
}
