//! The wire format: one JSON object per line, `"v": 1`, `"req"` naming the
//! request; replies carry `"v"`, `"ok"` and, when `ok` is false, `"error"`.
//! A request's `"id"` (any JSON value) is echoed in its reply.

use serde_json::{json, Map, Value};

/// The protocol version every request and reply carries as `"v"`.
pub const VERSION: u64 = 1;

/// The longest request line accepted (bytes, without the newline); longer
/// lines are discarded up to their newline and answered with an error.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

/// The requests' names, as `"req"` spells them.
pub const REQUESTS: [&str; 12] = [
    "status",
    "procedures",
    "take_control",
    "release_control",
    "start",
    "abort",
    "estop",
    "acknowledge",
    "subscribe_telemetry",
    "unsubscribe_telemetry",
    "auth",
    "set_gap",
];

/// A parsed request.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Status,
    Procedures,
    TakeControl,
    ReleaseControl,
    Start {
        procedure: String,
    },
    Abort,
    EStop,
    Acknowledge,
    /// Windows at `rate_hz` (1..=1000); `events`: stage changes and faults too.
    SubscribeTelemetry {
        rate_hz: f64,
        events: bool,
    },
    UnsubscribeTelemetry,
    /// The first line on a TCP connection.
    Auth {
        token: String,
    },
    /// The hold's gap command (m), for one magnet (1..=6) or all (`None`).
    SetGap {
        gap_m: f64,
        magnet: Option<u8>,
    },
}

/// A request line parsed: the request, or the error to reply; the `id` to echo either way.
pub fn parse_request(line: &[u8]) -> (Option<Value>, Result<Request, String>) {
    let value = match strict_json(line) {
        Ok(v) => v,
        Err(e) => return (None, Err(e)),
    };
    let Value::Object(obj) = value else {
        return (None, Err("a request is a JSON object".into()));
    };
    let id = obj.get("id").cloned();
    (id, request_of(&obj))
}

/// JSON as serde_json reads it, except that an object naming a key twice
/// is refused (serde_json keeps the last, so `{"req":"status","req":"start"}`
/// would mean what the first key does not say), at any depth.
pub fn strict_json(line: &[u8]) -> Result<Value, String> {
    use serde::de::DeserializeSeed;
    let mut de = serde_json::Deserializer::from_slice(line);
    let v = StrictValue
        .deserialize(&mut de)
        .and_then(|v| de.end().map(|()| v))
        .map_err(|e| format!("malformed JSON: {e}"))?;
    Ok(v)
}

/// A [`Value`] whose objects refuse a repeated key.
struct StrictValue;

impl<'de> serde::de::DeserializeSeed<'de> for StrictValue {
    type Value = Value;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> serde::de::Visitor<'de> for StrictValue {
    type Value = Value;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        Ok(serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number))
    }
    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_string()))
    }
    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }
    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut v = Vec::new();
        while let Some(x) = seq.next_element_seed(StrictValue)? {
            v.push(x);
        }
        Ok(Value::Array(v))
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut m = Map::new();
        while let Some(k) = map.next_key::<String>()? {
            if m.contains_key(&k) {
                return Err(serde::de::Error::custom(format!(
                    "the key \"{k}\" appears twice in one object"
                )));
            }
            let v = map.next_value_seed(StrictValue)?;
            m.insert(k, v);
        }
        Ok(Value::Object(m))
    }
}

fn request_of(obj: &Map<String, Value>) -> Result<Request, String> {
    match obj.get("v") {
        Some(v) if v.as_u64() == Some(VERSION) => {}
        Some(v) => {
            return Err(format!(
                "unsupported protocol version {v} (this is v {VERSION})"
            ))
        }
        None => return Err(format!("missing \"v\" (the protocol version, {VERSION})")),
    }
    let req = match obj.get("req") {
        Some(Value::String(s)) => s.as_str(),
        Some(_) => return Err("\"req\" must be a string".into()),
        None => return Err(format!("missing \"req\" (one of {})", REQUESTS.join(", "))),
    };
    Ok(match req {
        "status" => Request::Status,
        "procedures" => Request::Procedures,
        "take_control" => Request::TakeControl,
        "release_control" => Request::ReleaseControl,
        "start" => match obj.get("procedure") {
            Some(Value::String(p)) if !p.is_empty() => Request::Start {
                procedure: p.clone(),
            },
            _ => return Err("start needs \"procedure\": a procedure name (see procedures)".into()),
        },
        "abort" => Request::Abort,
        "estop" => Request::EStop,
        "acknowledge" => Request::Acknowledge,
        "subscribe_telemetry" => {
            let rate_hz = match obj.get("rate_hz") {
                None => 50.0,
                Some(v) => match v.as_f64() {
                    Some(r) if (1.0..=1000.0).contains(&r) => r,
                    _ => return Err(format!("rate_hz must be a number in 1..=1000, not {v}")),
                },
            };
            let events = match obj.get("events") {
                None => true,
                Some(Value::Bool(b)) => *b,
                Some(_) => return Err("\"events\" must be true or false".into()),
            };
            Request::SubscribeTelemetry { rate_hz, events }
        }
        "unsubscribe_telemetry" => Request::UnsubscribeTelemetry,
        "set_gap" => {
            let gap_m = match obj.get("gap_m").and_then(Value::as_f64) {
                Some(g) if g.is_finite() => g,
                _ => return Err("set_gap needs \"gap_m\": a gap in metres".into()),
            };
            let magnet = match obj.get("magnet") {
                None | Some(Value::Null) => None,
                Some(v) => match v.as_u64() {
                    Some(m @ 1..=6) => Some(m as u8),
                    _ => return Err(format!("\"magnet\" must be 1..=6, not {v}")),
                },
            };
            Request::SetGap { gap_m, magnet }
        }
        "auth" => match obj.get("token") {
            Some(Value::String(t)) => Request::Auth { token: t.clone() },
            _ => return Err("auth needs \"token\": a string".into()),
        },
        other => {
            return Err(format!(
                "unknown request `{other}` (one of {})",
                REQUESTS.join(", ")
            ))
        }
    })
}

/// A successful reply: `fields` (an object) with `v`, `ok: true` and the id.
pub fn ok_reply(id: Option<Value>, fields: Value) -> Value {
    let mut obj = match fields {
        Value::Object(m) => m,
        Value::Null => Map::new(),
        other => {
            let mut m = Map::new();
            m.insert("result".into(), other);
            m
        }
    };
    obj.insert("v".into(), json!(VERSION));
    obj.insert("ok".into(), json!(true));
    if let Some(id) = id {
        obj.insert("id".into(), id);
    }
    Value::Object(obj)
}

/// A refusal: `v`, `ok: false`, `error` and the id.
pub fn error_reply(id: Option<Value>, error: impl Into<String>) -> Value {
    let mut obj = Map::new();
    obj.insert("v".into(), json!(VERSION));
    obj.insert("ok".into(), json!(false));
    obj.insert("error".into(), json!(error.into()));
    if let Some(id) = id {
        obj.insert("id".into(), id);
    }
    Value::Object(obj)
}

/// What a [`LineSplitter`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Line {
    /// A line (in the buffer, without its newline).
    Line,
    /// A line longer than the limit, discarded up to its newline.
    TooLong,
}

/// Splits a byte stream into lines of at most `max` bytes, keeping no more
/// than that: a longer line is consumed and discarded up to its newline,
/// never buffered. Pure, so the readers of every transport share it.
#[derive(Debug)]
pub struct LineSplitter {
    max: usize,
    overflow: bool,
    /// Whether any byte of the present line has been seen.
    started: bool,
}

impl LineSplitter {
    pub fn new(max: usize) -> Self {
        Self {
            max,
            overflow: false,
            started: false,
        }
    }

    /// Whether part of a line has been read (its end not yet).
    pub fn in_line(&self) -> bool {
        self.started
    }

    /// Takes bytes from `avail` into `buf` (cleared by the caller before a
    /// line): how many were consumed and, if a line ended, which kind.
    pub fn feed(&mut self, avail: &[u8], buf: &mut Vec<u8>) -> (usize, Option<Line>) {
        if avail.is_empty() {
            return (0, None);
        }
        self.started = true;
        let (chunk, done, used) = match avail.iter().position(|&b| b == b'\n') {
            Some(i) => (&avail[..i], true, i + 1),
            None => (avail, false, avail.len()),
        };
        if !self.overflow {
            if buf.len() + chunk.len() > self.max {
                self.overflow = true;
                buf.clear();
            } else {
                buf.extend_from_slice(chunk);
            }
        }
        if !done {
            return (used, None);
        }
        (used, Some(self.end()))
    }

    /// The end of the stream: the line read so far, if any (a last line without a newline counts).
    pub fn finish(&mut self) -> Option<Line> {
        self.started.then(|| self.end())
    }

    fn end(&mut self) -> Line {
        let kind = if self.overflow {
            Line::TooLong
        } else {
            Line::Line
        };
        self.overflow = false;
        self.started = false;
        kind
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_and_refusals_name_the_problem() {
        let (id, r) =
            parse_request(br#"{"v":1,"req":"start","procedure":"six-decentralized","id":7}"#);
        assert_eq!(id, Some(json!(7)));
        assert_eq!(
            r,
            Ok(Request::Start {
                procedure: "six-decentralized".into()
            })
        );
        assert_eq!(
            parse_request(br#"{"v":1,"req":"status"}"#).1,
            Ok(Request::Status)
        );
        assert!(parse_request(b"garbage")
            .1
            .unwrap_err()
            .contains("malformed"));
        assert!(parse_request(br#"{"req":"status"}"#)
            .1
            .unwrap_err()
            .contains("\"v\""));
        assert!(parse_request(br#"{"v":2,"req":"status"}"#)
            .1
            .unwrap_err()
            .contains("version"));
        assert!(parse_request(br#"{"v":1,"req":"fly"}"#)
            .1
            .unwrap_err()
            .contains("unknown"));
        assert!(parse_request(br#"{"v":1,"req":"start"}"#).1.is_err());
        assert!(parse_request(br#"[1]"#).1.is_err());
        assert_eq!(
            parse_request(br#"{"v":1,"req":"set_gap","gap_m":0.0105,"magnet":2}"#).1,
            Ok(Request::SetGap {
                gap_m: 0.0105,
                magnet: Some(2)
            })
        );
        assert_eq!(
            parse_request(br#"{"v":1,"req":"subscribe_telemetry","rate_hz":10,"events":false}"#).1,
            Ok(Request::SubscribeTelemetry {
                rate_hz: 10.0,
                events: false
            })
        );
        for bad in [
            r#"{"v":1,"req":"subscribe_telemetry","rate_hz":0.5}"#,
            r#"{"v":1,"req":"subscribe_telemetry","rate_hz":1001}"#,
            r#"{"v":1,"req":"subscribe_telemetry","rate_hz":"fast"}"#,
            r#"{"v":1,"req":"subscribe_telemetry","events":1}"#,
            r#"{"v":1,"req":"auth"}"#,
            r#"{"v":1,"req":"set_gap"}"#,
            r#"{"v":1,"req":"set_gap","gap_m":"wide"}"#,
            r#"{"v":1,"req":"set_gap","gap_m":0.01,"magnet":7}"#,
        ] {
            assert!(parse_request(bad.as_bytes()).1.is_err(), "{bad}");
        }
    }

    use proptest::prelude::*;

    fn json_ish() -> impl Strategy<Value = Vec<u8>> {
        // Fragments of requests, recombined: nearer misses than random bytes.
        let frag = prop::sample::select(vec![
            "{",
            "}",
            "\"v\"",
            ":",
            "1",
            "2",
            ",",
            "\"req\"",
            "\"status\"",
            "\"start\"",
            "\"procedure\"",
            "\"rate_hz\"",
            "\"subscribe_telemetry\"",
            "\"auth\"",
            "\"token\"",
            "null",
            "[",
            "]",
            "1e999",
            "-0",
            "\"\\u0000\"",
            "\"id\"",
            " ",
            "true",
            "\"\\ud800\"",
            "\u{e9}",
            "\"events\"",
        ]);
        prop::collection::vec(frag, 0..24).prop_map(|v| v.concat().into_bytes())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10_000))]

        /// Arbitrary bytes never panic the parser; what is not a request gets
        /// an error reply that is one valid JSON line with `ok: false`.
        #[test]
        fn arbitrary_bytes_never_panic_and_get_an_error(
            bytes in prop_oneof![prop::collection::vec(any::<u8>(), 0..512), json_ish()]
        ) {
            let (id, r) = parse_request(&bytes);
            match r {
                Ok(_) => {
                    // Only a JSON object with "v": 1 and a known "req" parses.
                    let v: Value = serde_json::from_slice(&bytes).expect("it parsed");
                    prop_assert_eq!(v.get("v").and_then(Value::as_u64), Some(VERSION));
                }
                Err(e) => {
                    let reply = error_reply(id, e);
                    let text = serde_json::to_string(&reply).unwrap();
                    prop_assert!(!text.contains('\n'));
                    let back: Value = serde_json::from_str(&text).unwrap();
                    prop_assert_eq!(&back["ok"], &json!(false));
                    prop_assert!(back["error"].is_string());
                }
            }
            // The splitter never panics and never keeps more than its limit.
            for (_, line) in split(&bytes, 7, 16) {
                prop_assert!(line.len() <= 16);
            }
        }
    }

    /// Every line `s` splits into, fed `chunk` bytes at a time.
    fn split(bytes: &[u8], chunk: usize, max: usize) -> Vec<(Line, Vec<u8>)> {
        let mut sp = LineSplitter::new(max);
        let mut buf = Vec::new();
        let mut out = Vec::new();
        let mut rest = bytes;
        while !rest.is_empty() {
            let avail = &rest[..rest.len().min(chunk)];
            let (used, line) = sp.feed(avail, &mut buf);
            rest = &rest[used..];
            if let Some(l) = line {
                out.push((l, std::mem::take(&mut buf)));
            }
        }
        if let Some(l) = sp.finish() {
            out.push((l, buf));
        }
        out
    }

    #[test]
    fn a_key_given_twice_is_refused_at_any_depth() {
        let e = parse_request(br#"{"v":1,"req":"status","req":"start"}"#)
            .1
            .unwrap_err();
        assert!(e.contains("\"req\" appears twice"), "{e}");
        let e = parse_request(br#"{"v":1,"req":"status","id":{"a":1,"a":2}}"#)
            .1
            .unwrap_err();
        assert!(e.contains("\"a\" appears twice"), "{e}");
        assert_eq!(
            parse_request(br#"{"v":1,"req":"status","id":{"a":1,"b":[{"a":2}]}}"#).1,
            Ok(Request::Status)
        );
    }

    #[test]
    fn long_lines_are_discarded_not_buffered() {
        let mut input = vec![b'x'; 100];
        input.push(b'\n');
        input.extend_from_slice(b"ok\nlast");
        let lines = split(&input, 8, 10);
        assert_eq!(
            lines,
            vec![
                (Line::TooLong, vec![]),
                (Line::Line, b"ok".to_vec()),
                (Line::Line, b"last".to_vec())
            ]
        );
    }
}
