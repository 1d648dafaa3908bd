//! Property tests of the codec: every typed value survives encode -> decode;
//! random and mutated lines never decode to a request unless their CRC is
//! valid, and no byte sequence makes either side's decoder panic.

#[cfg(feature = "sim")]
use pickcell::link::protocol::SimVerb;
use pickcell::link::protocol::{
    self, DeviceLine, DeviceState, DoneReason, ErrorCode, Event, LineReader, OkBody, Reply,
    Request, RequestError, RxItem, StatusInfo, Verb, crc16,
};
use proptest::prelude::*;

const MAX_MS: u32 = 10_000;

fn arb_request() -> impl Strategy<Value = Request> {
    let ms = -(MAX_MS as i32)..=(MAX_MS as i32);
    #[allow(unused_mut)]
    let mut each: Vec<BoxedStrategy<Request>> = vec![
        Just(Request::Hello).boxed(),
        Just(Request::Ping).boxed(),
        prop::array::uniform5(ms).prop_map(Request::Move).boxed(),
        Just(Request::Stop).boxed(),
        Just(Request::Status).boxed(),
        any::<bool>().prop_map(Request::Led).boxed(),
        Just(Request::Reset).boxed(),
    ];
    // the simulator's verbs exist only in a build with it
    #[cfg(feature = "sim")]
    each.extend([
        Just(Request::Sim(SimVerb::Pose)).boxed(),
        Just(Request::Sim(SimVerb::Count)).boxed(),
    ]);
    prop::strategy::Union::new(each)
}

fn arb_code() -> impl Strategy<Value = ErrorCode> {
    prop::sample::select(ErrorCode::ALL.to_vec())
}

fn arb_event() -> impl Strategy<Value = Event> {
    prop_oneof![
        (0u32..1000, "[a-z0-9.]{1,12}").prop_map(|(protocol, fw_version)| Event::Boot {
            protocol,
            fw_version
        }),
        (
            any::<u8>(),
            prop::array::uniform5(-100_000i32..100_000),
            prop::sample::select(vec![
                DoneReason::Ok,
                DoneReason::Stopped,
                DoneReason::Watchdog,
                DoneReason::Estop
            ])
        )
            .prop_map(|(seq, actual_ms, why)| Event::Done {
                seq,
                actual_ms,
                why
            }),
        arb_code().prop_map(Event::Nak),
        Just(Event::Estop),
        "[A-Z][A-Z0-9_]{0,10}".prop_map(Event::Fault),
    ]
}

fn strip(mut v: Vec<u8>) -> Vec<u8> {
    assert_eq!(v.pop(), Some(b'\n'));
    v
}

/// Does a line carry a valid CRC over the text before its first `*`?
fn crc_valid(line: &[u8]) -> bool {
    let Some(star) = line.iter().position(|&b| b == b'*') else {
        return false;
    };
    let hex = &line[star + 1..];
    hex.len() == 4
        && hex
            .iter()
            .all(|b| b.is_ascii_digit() || (b'A'..=b'F').contains(b))
        && std::str::from_utf8(hex)
            .ok()
            .and_then(|h| u16::from_str_radix(h, 16).ok())
            == Some(crc16(&line[..star]))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn request_round_trip(seq in any::<u8>(), req in arb_request()) {
        let line = protocol::encode_request(seq, &req);
        prop_assert!(line.len() <= protocol::MAX_LINE_BYTES);
        prop_assert_eq!(protocol::decode_request(&strip(line), MAX_MS), Ok((seq, req)));
    }

    #[test]
    fn event_round_trip(ev in arb_event()) {
        let line = protocol::encode_event(&ev);
        prop_assert!(line.len() <= protocol::MAX_LINE_BYTES);
        prop_assert_eq!(protocol::decode_device_line(&strip(line)), Ok(DeviceLine::Event(ev)));
    }

    #[test]
    fn reply_round_trip(seq in any::<u8>(), code in arb_code(),
                        state in prop::sample::select(vec![DeviceState::Idle, DeviceState::Moving, DeviceState::Estop, DeviceState::Fault]),
                        rem in prop::array::uniform5(-10_000i32..10_000)) {
        let err = protocol::encode_err(seq, code);
        prop_assert_eq!(protocol::decode_device_line(&strip(err)), Ok(DeviceLine::Reply(Reply::Err { seq, code })));
        let body = OkBody::Status(StatusInfo { state, remaining_ms: rem });
        let ok = protocol::encode_ok(seq, &body.fields());
        prop_assert_eq!(
            protocol::decode_response(&strip(ok), Verb::Status),
            Ok(protocol::TypedLine::Ok { seq, body })
        );
    }

    /// Flip, insert or delete bytes of a valid request: whatever decodes to a
    /// request must carry a valid CRC (so a corrupted byte never moves a motor
    /// unless the corruption also forged the CRC, which the CRC makes rare,
    /// and then it must still be a well-formed request).
    #[test]
    fn mutated_requests_decode_only_with_a_valid_crc(
        seq in any::<u8>(), req in arb_request(),
        edits in prop::collection::vec((0usize..64, any::<u8>(), 0u8..3), 1..4)
    ) {
        let mut line = strip(protocol::encode_request(seq, &req));
        for (pos, byte, kind) in edits {
            let p = pos % (line.len() + 1);
            match kind {
                0 if p < line.len() => line[p] ^= byte | 1,
                1 => line.insert(p, byte),
                _ if p < line.len() => { line.remove(p); }
                _ => line.push(byte),
            }
        }
        let mut reader = LineReader::device();
        let mut stream = line.clone();
        stream.push(b'\n');
        for item in reader.push_all(&stream) {
            if let RxItem::Line(l) = item
                && protocol::decode_request(&l, MAX_MS).is_ok()
            {
                prop_assert!(crc_valid(&l), "decoded without a valid CRC: {}", protocol::escape(&l));
            }
        }
    }

    /// Random bytes: no panic on either side, and nothing decodes to a
    /// request without a valid CRC.
    #[test]
    fn random_bytes_never_panic_or_decode_without_crc(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let mut dev = LineReader::device();
        let mut host = LineReader::host();
        for item in dev.push_all(&bytes) {
            if let RxItem::Line(l) = item {
                match protocol::decode_request(&l, MAX_MS) {
                    Ok(_) | Err(RequestError::Err { .. }) => prop_assert!(crc_valid(&l)),
                    Err(RequestError::Nak(_)) => {}
                }
            }
        }
        for item in host.push_all(&bytes) {
            if let RxItem::Line(l) = item
                && protocol::decode_device_line(&l).is_ok()
            {
                prop_assert!(crc_valid(&l));
            }
        }
        for &verb in Verb::ALL {
            let _ = protocol::decode_response(&bytes, verb);
        }
    }

    /// Random text lines that look like the protocol, with a correct CRC
    /// appended: the decoder gives a request or a structured refusal, and a
    /// decoded request re-encodes to the same line.
    #[test]
    fn protocol_like_lines_with_valid_crc(body in "@[0-9]{1,3} (HELLO|PING|MOVE|STOP|STATUS|LED|RESET|SIM|JUMP)( -?[0-9]{1,6}| POSE| COUNT| x){0,6}") {
        let line = strip(protocol::frame(&body));
        match protocol::decode_request(&line, MAX_MS) {
            Ok((seq, req)) => prop_assert_eq!(strip(protocol::encode_request(seq, &req)), line),
            Err(RequestError::Nak(c)) => prop_assert!(matches!(c, ErrorCode::Syntax | ErrorCode::Range | ErrorCode::TooLong)),
            Err(RequestError::Err { code, .. }) => prop_assert!(matches!(code, ErrorCode::Syntax | ErrorCode::Range | ErrorCode::Unknown)),
        }
    }
}

/// A million 1-3 bit corruptions of valid requests, counted: CRC-16/CCITT
/// detects every error of up to 3 bits in lines this short, so no changed
/// line may decode. (The counts are printed for the report.)
#[test]
fn a_million_mutations_never_decode_without_a_valid_crc() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2024);
    let requests = [
        Request::Hello,
        Request::Ping,
        Request::Move([1200, -800, 0, 300, 0]),
        Request::Stop,
        Request::Status,
        Request::Led(true),
        Request::Reset,
        // the simulator's verb where the build has it, another LED otherwise
        #[cfg(feature = "sim")]
        Request::Sim(SimVerb::Pose),
        #[cfg(not(feature = "sim"))]
        Request::Led(false),
    ];
    let bases: Vec<Vec<u8>> = requests
        .iter()
        .enumerate()
        .map(|(i, r)| strip(protocol::encode_request(i as u8, r)))
        .collect();
    let n = 1_000_000;
    let mut decoded_forged = 0;
    let mut naks = 0;
    let mut unchanged = 0;
    for k in 0..n {
        let base = &bases[k % bases.len()];
        let mut l = base.clone();
        for _ in 0..rng.gen_range(1..4) {
            let p = rng.gen_range(0..l.len());
            l[p] ^= 1 << rng.gen_range(0..8);
        }
        if l == *base {
            // the same bit flipped twice
            unchanged += 1;
            continue;
        }
        match protocol::decode_request(&l, MAX_MS) {
            Ok(_) => {
                assert!(crc_valid(&l), "{}", protocol::escape(&l));
                decoded_forged += 1;
            }
            Err(RequestError::Nak(_)) => naks += 1,
            Err(RequestError::Err { .. }) => assert!(crc_valid(&l)),
        }
    }
    println!(
        "{n} mutated lines: {unchanged} unchanged (skipped), {naks} NAKed, {decoded_forged} decoded"
    );
    assert_eq!(decoded_forged, 0, "a corrupted line decoded");
    assert_eq!(naks, n - unchanged);
}
