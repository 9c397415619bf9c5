//! `maglevd ctl`: sends requests on one connection, prints each reply line.

use std::io::{self, BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

use serde_json::{json, Value};

use super::protocol::VERSION;

/// A command-line request: a JSON object as is, or a bare request name
/// (`status`) for the requests without arguments.
pub fn request_line(arg: &str) -> String {
    let t = arg.trim();
    if t.starts_with('{') {
        t.to_string()
    } else {
        json!({"v": VERSION, "req": t}).to_string()
    }
}

/// Sends the requests in order on one connection (control, held by the
/// connection, lasts across them) and returns the reply lines. Stops at the
/// first reply that is not `"ok": true` when `stop_on_error`.
pub fn send(
    socket: &Path,
    requests: &[String],
    timeout: Duration,
    stop_on_error: bool,
) -> io::Result<Vec<String>> {
    let stream = UnixStream::connect(socket).map_err(|e| {
        io::Error::new(
            e.kind(),
            format!("cannot connect to {}: {e}", socket.display()),
        )
    })?;
    stream.set_read_timeout(Some(timeout))?;
    let mut out = stream.try_clone()?;
    let mut reader = BufReader::new(stream);
    let mut replies = Vec::new();
    for r in requests {
        let mut line = request_line(r).replace('\n', " ");
        line.push('\n');
        out.write_all(line.as_bytes())?;
        let mut reply = String::new();
        if reader.read_line(&mut reply)? == 0 {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the server closed the connection",
            ));
        }
        let reply = reply.trim_end().to_string();
        let ok = serde_json::from_str::<Value>(&reply)
            .ok()
            .and_then(|v| v.get("ok").and_then(Value::as_bool))
            == Some(true);
        replies.push(reply);
        if !ok && stop_on_error {
            break;
        }
    }
    Ok(replies)
}
