//! MAVLink 2 message signing, as the spec defines it
//! (<https://mavlink.io/en/guide/message_signing.html>): a 13-byte trailer of
//! link id, a 48-bit timestamp in 10 µs units since 2015-01-01 00:00 UTC,
//! and the first 48 bits of SHA-256(key ‖ header ‖ payload ‖ CRC ‖ link id ‖
//! timestamp). `no_std` and without allocation (the `sha2` crate), so a
//! companion MCU signs and verifies with the same code as the host.
//!
//! The acceptance policy is ours (the `mavlink` crate's `SigningData` cannot
//! tell a forged frame from a replayed one, reads the wall clock itself and
//! panics on a poisoned lock):
//!
//! - with a key, an unsigned frame (MAVLink 1, or 2 without the flag) is
//!   rejected, as is a bad signature or a frame whose length is not its
//!   length byte's (a truncated copy of a genuine frame);
//! - a signed frame's timestamp must exceed the last one accepted on its
//!   stream `(link id, system, component)`; a stream seen for the first
//!   time may not be more than a minute older than the newest timestamp
//!   accepted or sent (the spec's replay rule);
//! - the state is updated only after the signature checks out, so forged
//!   frames cannot move it.
//!
//! **Time.** The caller gives each frame's timestamp. A host has a wall
//! clock ([`signing_timestamp`] of its Unix time). A companion MCU has none:
//! it takes the time from its peers ([`PeerClock`]) — the newest timestamp
//! of a frame that verified, advanced by its own millisecond clock since —
//! and sends nothing signed before one has verified. Stored nowhere, so a
//! reboot starts again from the vehicle's clock, which has moved on.
//!
//! Guarantees: streams are at most [`MAX_STREAMS`]; our own timestamps rise
//! by at least one per frame even if the caller's clock steps back.

use crate::link::wire::{
    encode_flagged, CRC_LEN, HEADER_V2, IFLAG_SIGNED, MAX_FRAME_LEN, SIGNATURE_LEN, STX_V2,
};
use crate::MavMessage;
use core::fmt;
use mavlink::MavHeader;
use sha2::{Digest, Sha256};

/// Key length, bytes.
pub const KEY_LEN: usize = 32;
/// Signed streams remembered for the replay check (a link carries a
/// handful of signed systems; a new stream beyond these is refused).
pub const MAX_STREAMS: usize = 16;
/// The longest key file read: 64 hex digits with room for whitespace.
pub const MAX_KEY_FILE_BYTES: u64 = 256;
/// 2015-01-01 00:00:00 UTC, Unix microseconds.
const SIGNING_EPOCH_UNIX_US: u64 = 1_420_070_400_000_000;
/// A new stream may start this far behind the newest timestamp (1 min in 10 µs).
const NEW_STREAM_MAX_AGE: u64 = 6_000_000;
/// Signing timestamp units (10 µs) per millisecond.
const UNITS_PER_MS: u64 = 100;
/// The signature's bytes: the first 48 bits of the hash.
const SIGNATURE_VALUE_LEN: usize = 6;
/// The timestamp's bytes.
const TIMESTAMP_LEN: usize = 6;

/// A 32-byte secret key.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; KEY_LEN]);

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

/// Why a key could not be read.
#[derive(Debug)]
pub enum KeyError {
    /// The file could not be read.
    #[cfg(feature = "std")]
    Io {
        /// The file.
        path: std::string::String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Neither 32 raw bytes nor 64 hex digits.
    Length(usize),
    /// The file is longer than any key file.
    TooLong,
    /// 64 characters, but not all hex digits.
    NotHex,
}

impl fmt::Display for KeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            #[cfg(feature = "std")]
            Self::Io { path, source } => write!(f, "cannot read signing key {path}: {source}"),
            Self::Length(n) => write!(
                f,
                "a signing key is 32 raw bytes or 64 hex digits, not {n} bytes"
            ),
            Self::TooLong => write!(
                f,
                "a signing key file is 32 raw bytes or 64 hex digits, and this one is longer \
                 than {MAX_KEY_FILE_BYTES} bytes"
            ),
            Self::NotHex => f.write_str("a 64-character signing key must be hex digits"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for KeyError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl SigningKey {
    /// A key from its bytes.
    pub const fn new(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// The key's bytes (to build them into a companion image).
    pub fn as_bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    /// 32 raw bytes, or 64 hex digits with surrounding whitespace (what
    /// `xxd -p -c 64` or `openssl rand -hex 32` write).
    pub fn parse(bytes: &[u8]) -> Result<Self, KeyError> {
        if let Ok(raw) = <[u8; KEY_LEN]>::try_from(bytes) {
            return Ok(Self(raw));
        }
        let text = bytes.trim_ascii();
        if text.len() != 2 * KEY_LEN {
            return Err(KeyError::Length(bytes.len()));
        }
        let digit = |c: u8| char::from(c).to_digit(16).ok_or(KeyError::NotHex);
        let mut key = [0; KEY_LEN];
        for (k, pair) in key.iter_mut().zip(text.chunks_exact(2)) {
            let (hi, lo) = match pair {
                [hi, lo] => (digit(*hi)?, digit(*lo)?),
                _ => return Err(KeyError::NotHex),
            };
            *k = (hi * 16 + lo) as u8;
        }
        Ok(Self(key))
    }

    /// The key in `path`, read no further than [`MAX_KEY_FILE_BYTES`] (a
    /// key file that is `/dev/zero` is refused, not read until memory runs
    /// out).
    #[cfg(feature = "std")]
    pub fn from_file(path: &std::path::Path) -> Result<Self, KeyError> {
        use std::io::Read;
        let io = |source| KeyError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut bytes = std::vec::Vec::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_KEY_FILE_BYTES + 1).read_to_end(&mut bytes))
            .map_err(io)?;
        if bytes.len() as u64 > MAX_KEY_FILE_BYTES {
            return Err(KeyError::TooLong);
        }
        Self::parse(&bytes)
    }
}

/// What a received frame's signature says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Signed with our key, and new on its stream.
    Accepted,
    /// Not signed.
    Unsigned,
    /// Signed, but not with our key, altered, or cut short.
    BadSignature,
    /// Signed with our key, but not newer than its stream's last frame (or,
    /// for a new stream, more than a minute old).
    Replayed,
    /// A new signed stream, and [`MAX_STREAMS`] are remembered already.
    TooManyStreams,
}

/// One signed stream's last timestamp.
#[derive(Clone, Copy, Debug)]
struct Stream {
    link_id: u8,
    system: u8,
    component: u8,
    last: u64,
}

/// Signs what we send and checks what we receive on one link.
#[derive(Clone, Debug)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    /// Our last timestamp sent.
    sent: u64,
    /// The newest timestamp sent or accepted.
    newest: u64,
    streams: heapless::Vec<Stream, MAX_STREAMS>,
}

/// 10 µs units since 2015-01-01, from Unix microseconds.
pub fn signing_timestamp(unix_us: u64) -> u64 {
    unix_us.saturating_sub(SIGNING_EPOCH_UNIX_US) / 10
}

/// SHA-256-48 of `key` and the frame's bytes up to its signature value.
fn signature(key: &SigningKey, signed_part: &[u8]) -> [u8; SIGNATURE_VALUE_LEN] {
    let mut hasher = Sha256::new();
    hasher.update(key.0);
    hasher.update(signed_part);
    let hash = hasher.finalize();
    let mut value = [0; SIGNATURE_VALUE_LEN];
    for (v, h) in value.iter_mut().zip(hash.iter()) {
        *v = *h;
    }
    value
}

impl Signer {
    /// Signs as `link_id` with `key`.
    pub const fn new(key: SigningKey, link_id: u8) -> Self {
        Self {
            key,
            link_id,
            sent: 0,
            newest: 0,
            streams: heapless::Vec::new(),
        }
    }

    /// The newest timestamp sent or accepted (10 µs units).
    pub fn newest(&self) -> u64 {
        self.newest
    }

    /// `message` from `header` as a signed MAVLink 2 frame stamped
    /// `timestamp` (10 µs units since 2015, raised to one past our last if
    /// it is not later); returns its length in `out` (0: not encodable).
    pub fn encode(
        &mut self,
        header: MavHeader,
        message: &MavMessage,
        timestamp: u64,
        out: &mut [u8; MAX_FRAME_LEN],
    ) -> usize {
        let n = encode_flagged(header, message, IFLAG_SIGNED, out);
        let end = n + SIGNATURE_LEN;
        if n == 0 || end > MAX_FRAME_LEN {
            return 0;
        }
        let timestamp = timestamp.max(self.sent + 1);
        self.sent = timestamp;
        self.newest = self.newest.max(timestamp);
        if let Some(link) = out.get_mut(n) {
            *link = self.link_id;
        }
        let stamp = timestamp.to_le_bytes();
        for (dst, src) in out
            .iter_mut()
            .skip(n + 1)
            .zip(stamp.iter().take(TIMESTAMP_LEN))
        {
            *dst = *src;
        }
        let value_at = end - SIGNATURE_VALUE_LEN;
        let value = signature(&self.key, out.get(..value_at).unwrap_or_default());
        for (dst, src) in out.iter_mut().skip(value_at).zip(value) {
            *dst = src;
        }
        end
    }

    /// Checks one whole frame (as the deframer passed it: CRC already good).
    pub fn verify(&mut self, frame: &[u8]) -> Verdict {
        let signed =
            frame.first() == Some(&STX_V2) && frame.get(2).is_some_and(|f| f & IFLAG_SIGNED != 0);
        if !signed {
            return Verdict::Unsigned;
        }
        let payload = frame.get(1).map_or(0, |&n| usize::from(n));
        if frame.len() != HEADER_V2 + payload + CRC_LEN + SIGNATURE_LEN {
            return Verdict::BadSignature;
        }
        let value_at = frame.len() - SIGNATURE_VALUE_LEN;
        let (Some(signed_part), Some(value)) = (frame.get(..value_at), frame.get(value_at..))
        else {
            return Verdict::BadSignature;
        };
        if signature(&self.key, signed_part) != value {
            return Verdict::BadSignature;
        }
        let byte = |i: usize| frame.get(i).copied().unwrap_or(0);
        let trailer = value_at - TIMESTAMP_LEN - 1;
        let mut stamp = [0u8; 8];
        for (k, b) in stamp.iter_mut().enumerate().take(TIMESTAMP_LEN) {
            *b = byte(trailer + 1 + k);
        }
        let timestamp = u64::from_le_bytes(stamp);
        let (link_id, system, component) = (byte(trailer), byte(5), byte(6));
        let known = self
            .streams
            .iter_mut()
            .find(|s| (s.link_id, s.system, s.component) == (link_id, system, component));
        match known {
            Some(s) if timestamp <= s.last => return Verdict::Replayed,
            Some(s) => s.last = timestamp,
            None if timestamp + NEW_STREAM_MAX_AGE < self.newest => return Verdict::Replayed,
            None => {
                let stream = Stream {
                    link_id,
                    system,
                    component,
                    last: timestamp,
                };
                if self.streams.push(stream).is_err() {
                    return Verdict::TooManyStreams;
                }
            }
        }
        self.newest = self.newest.max(timestamp);
        Verdict::Accepted
    }
}

/// A signing clock for a caller without a wall clock (see the module
/// notes): anchored at the newest timestamp of a frame that verified, then
/// advanced by the caller's milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PeerClock {
    anchor: Option<(u64, u64)>,
}

impl PeerClock {
    /// A clock with no anchor yet.
    pub const fn new() -> Self {
        Self { anchor: None }
    }

    /// A frame verified at `now_ms`; `signer` holds its timestamp.
    pub fn verified(&mut self, signer: &Signer, now_ms: u64) {
        let ahead = self.now(now_ms).is_some_and(|t| t >= signer.newest());
        if !ahead {
            self.anchor = Some((signer.newest(), now_ms));
        }
    }

    /// The timestamp to sign with at `now_ms` (`None`: nothing has verified
    /// yet, so nothing may be sent).
    pub fn now(&self, now_ms: u64) -> Option<u64> {
        let (stamp, at) = self.anchor?;
        Some(stamp.saturating_add(now_ms.saturating_sub(at).saturating_mul(UNITS_PER_MS)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::wire::encode;
    use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};

    const T0: u64 = 1_765_000_000_000_000; // a Unix time in 2025, µs

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn header(system: u32) -> MavHeader {
        MavHeader {
            system_id: system,
            component_id: 1,
            sequence: 0,
        }
    }

    fn signed(signer: &mut Signer, system: u32, unix_us: u64) -> Vec<u8> {
        let mut out = [0; MAX_FRAME_LEN];
        let n = signer.encode(
            header(system),
            &heartbeat(),
            signing_timestamp(unix_us),
            &mut out,
        );
        out[..n].to_vec()
    }

    #[test]
    fn our_signature_is_the_mavlink_crates() {
        let key = SigningKey::new(core::array::from_fn(|i| i as u8 * 7));
        let frame = signed(&mut Signer::new(key.clone(), 9), 42, T0);
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        raw.as_mut_slice()[..frame.len()].copy_from_slice(&frame);
        let mut theirs = [0; 6];
        raw.calculate_signature(&key.0, &mut theirs);
        assert_eq!(raw.signature_value(), theirs);
        assert_eq!(raw.signature_link_id(), 9);
        assert_eq!(raw.signature_timestamp(), signing_timestamp(T0));
    }

    #[test]
    fn a_truncated_copy_of_a_genuine_frame_is_refused() {
        let key = SigningKey::new([6; 32]);
        let frame = signed(&mut Signer::new(key.clone(), 0), 1, T0);
        let mut rx = Signer::new(key, 0);
        assert_eq!(rx.verify(&frame[..frame.len() - 1]), Verdict::BadSignature);
        let mut longer = frame.clone();
        longer.push(0);
        assert_eq!(rx.verify(&longer), Verdict::BadSignature);
        assert_eq!(rx.verify(&frame), Verdict::Accepted);
    }

    #[test]
    fn a_peer_clock_starts_at_the_first_verified_frame_and_runs_on() {
        let key = SigningKey::new([2; 32]);
        let mut rx = Signer::new(key.clone(), 0);
        let mut clock = PeerClock::new();
        assert_eq!(clock.now(5), None);
        let frame = signed(&mut Signer::new(key, 0), 1, T0);
        assert_eq!(rx.verify(&frame), Verdict::Accepted);
        clock.verified(&rx, 1_000);
        assert_eq!(clock.now(1_000), Some(signing_timestamp(T0)));
        assert_eq!(clock.now(1_250), Some(signing_timestamp(T0) + 25_000));
        // An older verified frame does not pull it back.
        clock.verified(&rx, 2_000);
        assert_eq!(clock.now(2_000), Some(signing_timestamp(T0) + 100_000));
    }

    #[test]
    fn keys_are_raw_bytes_or_hex() {
        let hex = b"000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f\n";
        let key = SigningKey::parse(hex).unwrap();
        let raw: [u8; 32] = core::array::from_fn(|i| i as u8);
        assert_eq!(key, SigningKey::new(raw));
        assert_eq!(SigningKey::parse(&raw).unwrap(), key);
        assert!(matches!(
            SigningKey::parse(b"abc"),
            Err(KeyError::Length(3))
        ));
        assert!(matches!(
            SigningKey::parse(&[b'z'; 64]),
            Err(KeyError::NotHex)
        ));
        assert_eq!(format!("{key:?}"), "SigningKey(..)");
    }

    #[test]
    fn our_frames_verify_with_our_key_and_not_with_another() {
        let key = SigningKey::new([7; 32]);
        let mut ours = Signer::new(key.clone(), 0);
        let mut theirs = Signer::new(key, 0);
        let mut stranger = Signer::new(SigningKey::new([8; 32]), 0);
        let frame = signed(&mut ours, 1, T0);
        assert_eq!(frame[2] & IFLAG_SIGNED, IFLAG_SIGNED);
        assert_eq!(stranger.verify(&frame), Verdict::BadSignature);
        assert_eq!(theirs.verify(&frame), Verdict::Accepted);
        // The same frame again is a replay.
        assert_eq!(theirs.verify(&frame), Verdict::Replayed);
    }

    #[test]
    fn unsigned_and_altered_frames_are_refused() {
        let key = SigningKey::new([1; 32]);
        let mut s = Signer::new(key.clone(), 0);
        let mut out = [0; MAX_FRAME_LEN];
        let n = encode(header(1), &heartbeat(), &mut out);
        assert_eq!(s.verify(&out[..n]), Verdict::Unsigned);
        let mut frame = signed(&mut Signer::new(key, 0), 1, T0);
        let last = frame.len() - 1;
        frame[last] ^= 1;
        assert_eq!(s.verify(&frame), Verdict::BadSignature);
    }

    #[test]
    fn timestamps_rise_even_when_the_wall_clock_steps_back() {
        let key = SigningKey::new([3; 32]);
        let mut tx = Signer::new(key.clone(), 0);
        let mut rx = Signer::new(key, 0);
        let a = signed(&mut tx, 1, T0);
        let b = signed(&mut tx, 1, T0 - 5_000_000);
        assert_eq!(rx.verify(&a), Verdict::Accepted);
        assert_eq!(rx.verify(&b), Verdict::Accepted);
    }

    #[test]
    fn a_new_stream_a_minute_behind_is_a_replay() {
        let key = SigningKey::new([4; 32]);
        let mut rx = Signer::new(key.clone(), 0);
        assert_eq!(
            rx.verify(&signed(&mut Signer::new(key.clone(), 0), 1, T0)),
            Verdict::Accepted
        );
        let old = signed(&mut Signer::new(key.clone(), 0), 2, T0 - 61_000_000);
        assert_eq!(rx.verify(&old), Verdict::Replayed);
        let recent = signed(&mut Signer::new(key, 0), 3, T0 - 59_000_000);
        assert_eq!(rx.verify(&recent), Verdict::Accepted);
    }

    #[test]
    fn the_stream_table_is_bounded() {
        let key = SigningKey::new([5; 32]);
        let mut rx = Signer::new(key.clone(), 0);
        for system in 0..MAX_STREAMS as u32 {
            let f = signed(&mut Signer::new(key.clone(), 0), system, T0);
            assert_eq!(rx.verify(&f), Verdict::Accepted);
        }
        let f = signed(&mut Signer::new(key, 0), 200, T0);
        assert_eq!(rx.verify(&f), Verdict::TooManyStreams);
    }
}
