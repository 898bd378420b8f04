// The framing's tests, included twice by `wire.rs`: once reading the whole
// dialect and once the companion's subset (`SUBSET`), so one test build
// checks both readers.

use super::*;
use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
use proptest::prelude::*;

/// The deframer under test.
type Deframer = super::Deframer<SUBSET>;

/// [`super::encode`] with the messages of the reader under test.
fn encode(header: MavHeader, message: &MavMessage, out: &mut [u8; MAX_FRAME_LEN]) -> usize {
    encode_with::<SUBSET>(header, message, 0, out)
}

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
/// counted as not read — not dropped, not decoded; the whole dialect's
/// reader decodes it.
#[test]
fn the_companion_subset_reads_its_messages_and_counts_the_others() {
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let attitude = MavMessage::ATTITUDE(mavlink::dialects::common::ATTITUDE_DATA::default());
    let mut out = [0u8; MAX_FRAME_LEN];
    let sent = encode(header, &attitude, &mut out);
    if SUBSET {
        assert_eq!(sent, 0, "not one the companion sends");
    } else {
        assert_eq!(&out[..sent], crate_frame(header, &attitude).as_slice());
    }
    let mut d = Deframer::empty();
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
    if SUBSET {
        assert!(matches!(
            results[0],
            Err(WireError::NotRead { message_id: 30 })
        ));
    } else {
        assert_eq!(results[0].as_ref().map(|f| f.message.clone()), Ok(attitude));
    }
    assert_eq!(
        results[1].as_ref().map(|f| f.message.clone()),
        Ok(heartbeat())
    );
    let stats = d.stats();
    let (read, not_read) = if SUBSET { (1, 1) } else { (2, 0) };
    assert_eq!(
        (stats.frames, stats.not_read, stats.dropped()),
        (read, not_read, 0)
    );
}

/// A good frame leaves whole, read or not: start markers in its payload
/// are not scanned as frames (they were: 30 drops in a 500 s PIL flight,
/// from GPS_RAW_INT, which the companion does not read).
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
    let mut d = Deframer::empty();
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
    assert_eq!(
        (d.stats().not_read, d.stats().dropped()),
        (u64::from(SUBSET), 0)
    );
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
    let mut d = Deframer::empty();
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
    let mut d = Deframer::empty();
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
    let mut d = Deframer::empty();
    assert!(feed(&mut d, &bytes[..n - 3]).is_empty());
    assert_eq!(finish(&mut d), vec![Err(WireError::Malformed)]);
    assert_eq!(d.stats().malformed, 1);
}

#[test]
fn unknown_incompatibility_flags_are_refused() {
    let (mut bytes, n) = frame_bytes(1);
    bytes[2] = 0x80;
    let mut d = Deframer::empty();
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
    let mut d = Deframer::empty();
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
    let mut d = Deframer::empty();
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
        let mut d = Deframer::empty();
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
        let mut d = Deframer::empty();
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
