//! The simulated bogie out of process (issue 5): `maglev-sim serve` runs the
//! plant and its amplifiers' heartbeat watchdog in real time behind a
//! virtual DAQ, and the daemon reaches it through the same `Daq` trait as
//! the boards ([`RemoteDaq`]). A test can then `kill -9` the daemon,
//! `SIGSTOP` it or starve it of CPU while the bench runs on, as the real
//! bench would.
//!
//! Transport: a Unix `SOCK_SEQPACKET` socket ([`seqpacket`]): connection
//! oriented, so a dead client is an end of file on the server's side and a
//! restarted one simply connects again; message boundaries kept, so each
//! fixed-size message ([`wire`]) is one record with no framing to parse.
//! Shared memory with a seqlock would shave a syscall per tick but would
//! leave the server to guess a client's death from a stale counter; the
//! socket's round trip fits the 100 us period with room to spare
//! (`maglev-sim serve` reports its lateness).

pub mod client;
pub mod seqpacket;
pub mod server;
pub mod wire;

pub use client::{RemoteDaq, RemoteOptions};
pub use server::{serve, Bench, BenchConfig, ServeOptions};
pub use wire::{Hello, Welcome};
