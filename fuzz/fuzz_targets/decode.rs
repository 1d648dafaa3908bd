//! Fuzz the protocol decoder on both sides: any bytes through the device's
//! line reader and request decoder, and through the host's reader and device
//! line decoder. Asserts what must hold for every input: no panic, and
//! nothing decodes without a valid CRC.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pickcell::link::protocol::{self, LineReader, RequestError, RxItem, Verb};

fn crc_valid(line: &[u8]) -> bool {
    let Some(star) = line.iter().position(|&b| b == b'*') else {
        return false;
    };
    let hex = &line[star + 1..];
    hex.len() == 4
        && std::str::from_utf8(hex)
            .ok()
            .filter(|h| h.bytes().all(|b| b.is_ascii_digit() || (b'A'..=b'F').contains(&b)))
            .and_then(|h| u16::from_str_radix(h, 16).ok())
            == Some(protocol::crc16(&line[..star]))
}

fuzz_target!(|data: &[u8]| {
    let mut dev = LineReader::device();
    for item in dev.push_all(data) {
        if let RxItem::Line(l) = item {
            match protocol::decode_request(&l, 10_000) {
                Ok((seq, req)) => {
                    assert!(crc_valid(&l));
                    let mut again = protocol::encode_request(seq, &req);
                    again.pop();
                    assert_eq!(again, l);
                }
                Err(RequestError::Err { .. }) => assert!(crc_valid(&l)),
                Err(RequestError::Nak(_)) => {}
            }
        }
    }
    let mut host = LineReader::host();
    for item in host.push_all(data) {
        if let RxItem::Line(l) = item {
            if protocol::decode_device_line(&l).is_ok() {
                assert!(crc_valid(&l));
            }
            for verb in [Verb::Hello, Verb::Status, Verb::SimPose, Verb::SimCount, Verb::Move] {
                let _ = protocol::decode_response(&l, verb);
            }
        }
    }
});
