//! Holds the Rust codec to the shared test vectors, `tests/vectors/protocol.txt`
//! (the firmware's host tests read the same file). Each vector's byte stream
//! is fed through the receiver of its side and the items it produces are
//! written in the file's canonical text and compared; every OK/ERR/EVT item
//! of the device side is also encoded back and must give the exact bytes.

use pickcell::link::protocol::{
    self, DeviceLine, LineReader, Reply, RequestError, RxItem, TypedLine, Verb,
};

const VECTORS: &str = include_str!("vectors/protocol.txt");
const MAX_MS: u32 = 10_000;

fn unescape(s: &str) -> Vec<u8> {
    let b = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'\\' && i + 1 < b.len() {
            match b[i + 1] {
                b'n' => out.push(b'\n'),
                b'r' => out.push(b'\r'),
                b't' => out.push(b'\t'),
                b'\\' => out.push(b'\\'),
                b'x' => {
                    let h = std::str::from_utf8(&b[i + 2..i + 4]).expect("hex escape");
                    out.push(u8::from_str_radix(h, 16).expect("hex escape"));
                    i += 4;
                    continue;
                }
                other => panic!("unknown escape \\{}", other as char),
            }
            i += 2;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    out
}

struct Vector {
    lineno: usize,
    kind: String,
    raw: Vec<u8>,
    expect: Vec<String>,
}

fn vectors() -> Vec<Vector> {
    let mut v = Vec::new();
    for (i, line) in VECTORS.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let cols: Vec<&str> = line.split('\t').collect();
        assert_eq!(cols.len(), 3, "line {}: need 3 columns: {line:?}", i + 1);
        assert!(line.len() <= 512, "line {} is longer than 512 bytes", i + 1);
        let mut raw = unescape(cols[1]);
        raw.push(b'\n');
        let expect = if cols[2].is_empty() {
            Vec::new()
        } else {
            cols[2].split("; ").map(str::to_string).collect()
        };
        v.push(Vector {
            lineno: i + 1,
            kind: cols[0].to_string(),
            raw,
            expect,
        });
    }
    v
}

fn device_side(raw: &[u8]) -> Vec<String> {
    let mut r = LineReader::device();
    r.push_all(raw)
        .into_iter()
        .map(|item| match item {
            RxItem::Estop => "ESTOP".to_string(),
            RxItem::TooLong => "NAK 8 TOOLONG".to_string(),
            RxItem::Line(l) => match protocol::decode_request(&l, MAX_MS) {
                Ok((seq, req)) => {
                    // encoding the decoded request gives the same line back
                    let mut again = protocol::encode_request(seq, &req);
                    again.pop();
                    let clean: Vec<u8> = l.clone();
                    assert_eq!(again, clean, "re-encoding {}", protocol::escape(&l));
                    format!("REQ {seq} {}", req.body_text())
                }
                Err(RequestError::Nak(c)) => format!("NAK {c}"),
                Err(RequestError::Err { seq, code }) => format!("ERR {seq} {code}"),
            },
        })
        .collect()
}

fn host_side(raw: &[u8], verb: Option<Verb>) -> Vec<(String, Option<Vec<u8>>)> {
    let mut r = LineReader::host();
    r.push_all(raw)
        .into_iter()
        .map(|item| match item {
            RxItem::Estop => unreachable!("the host reader has no e-stop byte"),
            RxItem::TooLong => ("BAD 8 TOOLONG".to_string(), None),
            RxItem::Line(l) => match verb {
                None => match protocol::decode_device_line(&l) {
                    Ok(DeviceLine::Reply(rep)) => {
                        let text = match &rep {
                            Reply::Ok { seq, fields } => {
                                let mut s = format!("OK {seq}");
                                for f in fields {
                                    s.push(' ');
                                    s.push_str(f);
                                }
                                s
                            }
                            Reply::Err { seq, code } => format!("ERR {seq} {code}"),
                        };
                        (text, Some(protocol::encode_reply(&rep)))
                    }
                    Ok(DeviceLine::Event(ev)) => (
                        format!("EVT {}", ev.body_text()),
                        Some(protocol::encode_event(&ev)),
                    ),
                    Err(e) => (format!("BAD {}", e.code), None),
                },
                Some(verb) => match protocol::decode_response(&l, verb) {
                    Ok(TypedLine::Ok { seq, body }) => {
                        let fields = body.fields();
                        let mut s = format!("OK {seq}");
                        for f in &fields {
                            s.push(' ');
                            s.push_str(f);
                        }
                        (s, Some(protocol::encode_ok(seq, &fields)))
                    }
                    Ok(TypedLine::Err { seq, code }) => (
                        format!("ERR {seq} {code}"),
                        Some(protocol::encode_err(seq, code)),
                    ),
                    Ok(TypedLine::Event(ev)) => (
                        format!("EVT {}", ev.body_text()),
                        Some(protocol::encode_event(&ev)),
                    ),
                    Err(e) => (format!("BAD {}", e.code), None),
                },
            },
        })
        .collect()
}

/// The verb token of a one-line request vector (`SIM` in `@8 SIM POSE*0E0A`).
fn request_verb(raw: &[u8]) -> Option<String> {
    let text = String::from_utf8_lossy(raw);
    let line = text.trim_end_matches('\n');
    if line.contains('\n') {
        return None;
    }
    let body = line.split('*').next()?;
    body.split(' ').nth(1).map(str::to_string)
}

/// What a vector expects of this build. A build without the simulator has
/// no `SIM` verbs and answers them as the firmware does (the vector file's
/// header): `ERR <seq> 3 UNKNOWN` where the file expects a `SIM` request to
/// decode or to be refused after its seq (NAKs come first and stay); the
/// `rsp:SIM_*` vectors have no verb to check against (`None`).
fn expected(v: &Vector) -> Option<Vec<String>> {
    if cfg!(feature = "sim") || v.kind == "dev" {
        return Some(v.expect.clone());
    }
    if v.kind.starts_with("rsp:SIM_") {
        return None;
    }
    if v.kind.starts_with("rsp:") || request_verb(&v.raw).as_deref() != Some("SIM") {
        assert!(
            v.kind != "req" || !String::from_utf8_lossy(&v.raw).contains(" SIM"),
            "line {}: a SIM request in a vector of several lines",
            v.lineno
        );
        return Some(v.expect.clone());
    }
    Some(
        v.expect
            .iter()
            .map(|e| {
                let w: Vec<&str> = e.split(' ').collect();
                match w[..] {
                    ["REQ", seq, ..] | ["ERR", seq, ..] => format!("ERR {seq} 3 UNKNOWN"),
                    _ => e.clone(),
                }
            })
            .collect(),
    )
}

#[test]
fn every_vector_decodes_as_written() {
    let all = vectors();
    assert!(all.len() > 150, "only {} vectors", all.len());
    let mut failures = Vec::new();
    let mut skipped = 0;
    for v in &all {
        let Some(expect) = expected(v) else {
            skipped += 1;
            continue;
        };
        let got: Vec<String> = match v.kind.as_str() {
            "req" => device_side(&v.raw),
            "dev" => host_side(&v.raw, None).into_iter().map(|x| x.0).collect(),
            k if k.starts_with("rsp:") => {
                let verb = Verb::from_name(&k[4..])
                    .unwrap_or_else(|| panic!("line {}: unknown verb in {k}", v.lineno));
                host_side(&v.raw, Some(verb))
                    .into_iter()
                    .map(|x| x.0)
                    .collect()
            }
            k => panic!("line {}: unknown kind {k}", v.lineno),
        };
        if got != expect {
            failures.push(format!(
                "line {}: {} {:?}: expected {:?}, got {:?}",
                v.lineno,
                v.kind,
                protocol::escape(&v.raw),
                expect,
                got
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // only the simulator's typed responses are left out, and only without it
    let sim_responses = all
        .iter()
        .filter(|v| v.kind.starts_with("rsp:SIM_"))
        .count();
    assert!(sim_responses > 0);
    assert_eq!(
        skipped,
        if cfg!(feature = "sim") {
            0
        } else {
            sim_responses
        }
    );
}

/// Device-side lines with one item that decodes to something: encoding that
/// value gives exactly the raw line (the vectors double as encoder tests).
#[test]
fn device_lines_encode_back_to_their_bytes() {
    let mut checked = 0;
    for v in vectors().iter().filter(|v| v.kind != "req") {
        // '\r's and a leading '\n' (BOOT's) are not encoded back
        if v.raw.contains(&b'\r') || v.raw.starts_with(b"\n") {
            continue;
        }
        let verb = v.kind.strip_prefix("rsp:").and_then(Verb::from_name);
        let items = host_side(&v.raw, verb);
        if items.len() != 1 {
            continue;
        }
        if let Some(bytes) = &items[0].1 {
            assert_eq!(
                protocol::escape(bytes),
                protocol::escape(&v.raw),
                "line {}",
                v.lineno
            );
            checked += 1;
        }
    }
    assert!(checked > 40, "only {checked} encoding vectors");
}

/// Every CRC in a vector that is meant to be valid is checked with the `crc`
/// crate, independently of the codec: the lines expected to decode carry the
/// CRC-16/CCITT-FALSE of their body.
#[test]
fn crc_values_in_the_vectors_are_those_of_the_crc_crate() {
    let crc = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740);
    assert_eq!(crc.checksum(b"123456789"), 0x29B1);
    let mut checked = 0;
    for v in vectors() {
        let one_item = v.expect.len() == 1;
        // everything but CRC failures, overlong lines and e-stops passed the CRC check
        let decodes = v.expect.iter().all(|e| {
            let crc_failure =
                (e.starts_with("NAK") || e.starts_with("BAD")) && e.ends_with(" 1 CRC");
            !crc_failure && !e.ends_with("TOOLONG") && e != "ESTOP"
        });
        if !(one_item && decodes) {
            continue;
        }
        let clean: Vec<u8> = v.raw.iter().copied().filter(|&b| b != b'\r').collect();
        let line = std::str::from_utf8(&clean).expect("ascii");
        let line = line.trim_end_matches('\n');
        let line = line.rsplit('\n').next().unwrap_or(line);
        let (body, hex) = line.rsplit_once('*').expect("a * in a decoding vector");
        assert_eq!(
            format!("{:04X}", crc.checksum(body.as_bytes())),
            hex,
            "line {}",
            v.lineno
        );
        checked += 1;
    }
    assert!(checked > 140, "only {checked} CRCs checked");
    println!("{checked} CRCs checked");
}

#[test]
fn vectors_cover_every_verb_event_and_error_code() {
    let text = VECTORS;
    for verb in [
        "REQ 1 HELLO",
        "PING",
        "MOVE",
        "STOP",
        "STATUS",
        "LED 1",
        "LED 0",
        "RESET",
        "SIM POSE",
        "SIM COUNT",
    ] {
        assert!(text.contains(verb), "no vector with {verb}");
    }
    for ev in [
        "EVT BOOT",
        "EVT DONE",
        "EVT NAK",
        "EVT ESTOP",
        "EVT FAULT",
        " OK\n",
        " STOPPED\n",
        " WATCHDOG\n",
        " ESTOP\n",
    ] {
        assert!(text.contains(ev), "no vector with {ev:?}");
    }
    let items: Vec<String> = vectors().into_iter().flat_map(|v| v.expect).collect();
    for c in protocol::ErrorCode::ALL {
        let nak = format!("EVT NAK {c}");
        assert!(items.contains(&nak), "no vector with {nak}");
        let err = format!(" {c}");
        assert!(
            items
                .iter()
                .any(|i| i.starts_with("ERR ") && i.ends_with(&err)),
            "no response vector with ERR <seq> {c}"
        );
    }
    for needle in ["NAK 8 TOOLONG", "\\r", "\\x18", "NAK 4 RANGE", "*60bd"] {
        assert!(text.contains(needle), "no vector with {needle}");
    }
}
