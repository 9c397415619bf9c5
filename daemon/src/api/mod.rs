//! The operator API of `maglevd serve` (issue 7): newline-delimited JSON on
//! a Unix socket, one request per line, one reply per line. The protocol is
//! documented in `daemon/README.md` ("The operator API").
//!
//! - [`protocol`]: requests, replies, the bounded line reader.
//! - [`server`]: the socket server, clients, roles and the run worker.
//! - [`client`]: `maglevd ctl`, a client for scripts.

pub mod client;
pub mod protocol;
pub mod server;
pub mod telemetry;

pub use protocol::{Request, MAX_LINE_BYTES, VERSION};
pub use server::{
    default_socket_path, group_allows, lookup_group, serve, Group, ServeOptions, MAX_CLIENTS,
};
