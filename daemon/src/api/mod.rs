//! The operator API of `maglevd serve` (issue 7, on tokio since issue 24):
//! newline-delimited JSON on a Unix socket (and opt-in TCP with a token),
//! one request per line, one reply per line. The protocol is documented in
//! `daemon/README.md` ("The operator API"), its bounds and the e-stop's
//! path in SAFETY.md.
//!
//! - [`protocol`]: requests, replies, the strict JSON reader, the line splitter.
//! - [`server`]: the runtime, the listeners and the accept loop.
//! - [`admission`]: the bounds (pending pool, per-uid and total limits,
//!   deadlines, the TCP token's rate limit).
//! - [`connection`]: one connection's handshake, reader and writer.
//! - [`session`]: clients, control, runs (one task, no lock).
//! - [`estop`]: the latch every connection trips directly.
//! - [`telemetry`]: the decimation and the fan-out hub.
//! - [`gap_limits`]: what `set_gap` may ask of a hold.
//! - [`socket`]: the socket file, its group, its peers.
//! - [`client`]: `maglevd ctl`, a client for scripts.

pub mod admission;
pub mod client;
pub mod connection;
pub mod estop;
pub mod gap_limits;
pub mod protocol;
pub mod server;
pub mod session;
pub mod socket;
pub mod telemetry;

pub use admission::Limits;
pub use protocol::{Request, MAX_LINE_BYTES, VERSION};
pub use server::{serve, ServeOptions};
pub use socket::{default_socket_path, group_allows, lookup_group, Group};
