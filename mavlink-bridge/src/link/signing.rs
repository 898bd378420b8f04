//! MAVLink 2 message signing, as the spec defines it
//! (<https://mavlink.io/en/guide/message_signing.html>): a 13-byte trailer of
//! link id, a 48-bit timestamp in 10 µs units since 2015-01-01 00:00 UTC,
//! and the first 48 bits of SHA-256(key ‖ header ‖ payload ‖ CRC ‖ link id ‖
//! timestamp).
//!
//! The hash is the `mavlink` crate's (`MAVLinkV2MessageRaw::calculate_signature`,
//! feature `mav2-message-signing`, over the `sha2` crate); the acceptance
//! policy is ours, because the crate's `SigningData` cannot tell a forged
//! frame from a replayed one and panics on a poisoned lock:
//!
//! - with a key, an unsigned frame (MAVLink 1, or 2 without the flag) is
//!   rejected, as is a bad signature;
//! - a signed frame's timestamp must exceed the last one accepted on its
//!   stream `(link id, system, component)`; a stream seen for the first
//!   time may not be more than a minute older than the newest timestamp
//!   accepted or sent (the spec's replay rule);
//! - the state is updated only after the signature checks out, so forged
//!   frames cannot move it.
//!
//! Guarantees: streams are at most [`MAX_STREAMS`]; our own timestamps rise
//! by at least one per frame even if the wall clock steps back.

use crate::link::wire::MAX_FRAME_LEN;
use crate::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use std::collections::HashMap;
use std::fmt;
use std::path::Path;

/// Key length, bytes.
pub const KEY_LEN: usize = 32;
/// Signed streams remembered for the replay check.
pub const MAX_STREAMS: usize = 64;
/// The longest key file read: 64 hex digits with room for whitespace.
pub const MAX_KEY_FILE_BYTES: u64 = 256;
/// 2015-01-01 00:00:00 UTC, Unix microseconds.
const SIGNING_EPOCH_UNIX_US: u64 = 1_420_070_400_000_000;
/// A new stream may start this far behind the newest timestamp (1 min in 10 µs).
const NEW_STREAM_MAX_AGE: u64 = 6_000_000;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

/// A 32-byte secret key.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; KEY_LEN]);

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

/// Why a key could not be read.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be read.
    #[error("cannot read signing key {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Neither 32 raw bytes nor 64 hex digits.
    #[error("a signing key is 32 raw bytes or 64 hex digits, not {0} bytes")]
    Length(usize),
    /// The file is longer than any key file.
    #[error("a signing key file is 32 raw bytes or 64 hex digits, and this one is longer than {MAX_KEY_FILE_BYTES} bytes")]
    TooLong,
    /// 64 characters, but not all hex digits.
    #[error("a 64-character signing key must be hex digits")]
    NotHex,
}

impl SigningKey {
    /// A key from its bytes.
    pub fn new(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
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
        let mut key = [0; KEY_LEN];
        for (k, pair) in key.iter_mut().zip(text.chunks_exact(2)) {
            let digits = std::str::from_utf8(pair).map_err(|_| KeyError::NotHex)?;
            *k = u8::from_str_radix(digits, 16).map_err(|_| KeyError::NotHex)?;
        }
        Ok(Self(key))
    }

    /// The key in `path`, read no further than [`MAX_KEY_FILE_BYTES`] (a
    /// key file that is `/dev/zero` is refused, not read until memory runs
    /// out).
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        use std::io::Read;
        let io = |source| KeyError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut bytes = Vec::new();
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
    /// Signed, but not with our key (or altered).
    BadSignature,
    /// Signed with our key, but not newer than its stream's last frame (or,
    /// for a new stream, more than a minute old).
    Replayed,
    /// A new signed stream, and [`MAX_STREAMS`] are remembered already.
    TooManyStreams,
}

/// Signs what we send and checks what we receive on one link.
#[derive(Debug)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    /// Our last timestamp sent.
    sent: u64,
    /// The newest timestamp sent or accepted.
    newest: u64,
    streams: HashMap<(u8, u32, u8), u64>,
}

/// 10 µs units since 2015-01-01, from Unix microseconds.
pub fn signing_timestamp(unix_us: u64) -> u64 {
    unix_us.saturating_sub(SIGNING_EPOCH_UNIX_US) / 10
}

impl Signer {
    /// Signs as `link_id` with `key`.
    pub fn new(key: SigningKey, link_id: u8) -> Self {
        Self {
            key,
            link_id,
            sent: 0,
            newest: 0,
            streams: HashMap::new(),
        }
    }

    /// `message` from `header` as a signed MAVLink 2 frame at wall time
    /// `unix_us`; returns its length in `out`.
    pub fn encode(
        &mut self,
        header: MavHeader,
        message: &MavMessage,
        unix_us: u64,
        out: &mut [u8; MAX_FRAME_LEN],
    ) -> usize {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, message);
        let timestamp = signing_timestamp(unix_us).max(self.sent + 1);
        self.sent = timestamp;
        self.newest = self.newest.max(timestamp);
        *raw.signature_link_id_mut() = self.link_id;
        let ts = timestamp.to_le_bytes();
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(ts.get(..6).unwrap_or(&[0; 6]));
        let mut signature = [0; 6];
        raw.calculate_signature(&self.key.0, &mut signature);
        raw.signature_value_mut().copy_from_slice(&signature);
        let bytes = raw.raw_bytes();
        let n = bytes.len().min(MAX_FRAME_LEN);
        if let (Some(dst), Some(src)) = (out.get_mut(..n), bytes.get(..n)) {
            dst.copy_from_slice(src);
        }
        n
    }

    /// Checks one whole frame (as the deframer passed it: CRC already good).
    pub fn verify(&mut self, frame: &[u8]) -> Verdict {
        let signed = frame.first() == Some(&STX_V2)
            && frame.get(2).is_some_and(|f| f & IFLAG_SIGNED != 0)
            && frame.len() > SIGNATURE_LEN;
        if !signed {
            return Verdict::Unsigned;
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        let n = frame.len().min(MAX_FRAME_LEN);
        if let (Some(dst), Some(src)) = (raw.as_mut_slice().get_mut(..n), frame.get(..n)) {
            dst.copy_from_slice(src);
        }
        let mut expected = [0; 6];
        raw.calculate_signature(&self.key.0, &mut expected);
        if expected != raw.signature_value() {
            return Verdict::BadSignature;
        }
        let timestamp = raw.signature_timestamp();
        let stream = (raw.signature_link_id(), raw.system_id(), raw.component_id());
        match self.streams.get(&stream) {
            Some(&last) if timestamp <= last => return Verdict::Replayed,
            Some(_) => {}
            None if timestamp + NEW_STREAM_MAX_AGE < self.newest => return Verdict::Replayed,
            None if self.streams.len() >= MAX_STREAMS => return Verdict::TooManyStreams,
            None => {}
        }
        self.streams.insert(stream, timestamp);
        self.newest = self.newest.max(timestamp);
        Verdict::Accepted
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
        let n = signer.encode(header(system), &heartbeat(), unix_us, &mut out);
        out[..n].to_vec()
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
