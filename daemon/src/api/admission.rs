//! Who gets in, and for how long: the bounds of `maglevd serve` in every
//! dimension a hostile or broken client could stretch (SAFETY.md, "The
//! operator API under hostile clients").
//!
//! - A connection is taken off the listen queue at once, always: the
//!   accept loop never stops accepting, so the kernel's backlog cannot
//!   fill. It then waits in the **pending pool** (at most
//!   [`Limits::max_pending`]) for its first request, within the handshake
//!   deadline (the whole handshake, TCP's `auth` line included, not per
//!   read). When the pool is full, the oldest pending connection of the
//!   uid that holds the most pending slots is closed to make room, so
//!   silent connections of one user cannot keep another user out.
//! - A first request of `estop` trips the latch **before admission**,
//!   whatever the limits say; then the connection is admitted or told why
//!   not and closed.
//! - Admitted clients are limited in total and per uid (TCP clients count
//!   as one uid); a client that sends no request for [`Limits::idle`]
//!   (unless it is subscribed to telemetry), takes longer than
//!   [`Limits::line`] to finish a line it started, or does not take its
//!   replies for [`Limits::write`] is closed.
//! - Wrong TCP tokens are rate-limited ([`AuthLimiter`]).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Every bound of the server.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Admitted clients at once.
    pub max_clients: usize,
    /// Admitted clients of one uid (TCP clients share one count).
    pub max_clients_per_uid: usize,
    /// Connections waiting for their first request.
    pub max_pending: usize,
    /// From the connection to its first request (TCP: its `auth` line
    /// and its first request), in total.
    pub handshake: Duration,
    /// An admitted client without a request for this long is closed,
    /// unless it is subscribed to telemetry.
    pub idle: Duration,
    /// A request line must end this long after its first byte.
    pub line: Duration,
    /// A client must take its lines (replies, stream) within this.
    pub write: Duration,
    /// Wrong TCP tokens accepted in a burst, then one per `auth_failure_interval`.
    pub auth_failure_burst: u32,
    pub auth_failure_interval: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_clients: 32,
            max_clients_per_uid: 16,
            max_pending: 64,
            handshake: Duration::from_secs(5),
            idle: Duration::from_secs(120),
            line: Duration::from_secs(10),
            write: Duration::from_secs(10),
            auth_failure_burst: 5,
            auth_failure_interval: Duration::from_secs(6),
        }
    }
}

/// Whose count a connection is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Bucket {
    /// A Unix-socket peer's uid (SO_PEERCRED).
    Uid(u32),
    /// Every TCP client (they have no kernel credentials).
    Tcp,
}

impl std::fmt::Display for Bucket {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Uid(u) => write!(f, "uid {u}"),
            Self::Tcp => f.write_str("TCP"),
        }
    }
}

/// Why an admission is refused, or `None`: `clients` are the admitted
/// clients' buckets.
pub fn refusal(limits: &Limits, clients: &[Bucket], bucket: Bucket) -> Option<String> {
    let mine = clients.iter().filter(|b| **b == bucket).count();
    if clients.len() >= limits.max_clients {
        Some(format!(
            "too many clients ({} connected, at most {})",
            clients.len(),
            limits.max_clients
        ))
    } else if mine >= limits.max_clients_per_uid {
        Some(format!(
            "too many clients for {bucket} ({mine} connected, at most {} per uid)",
            limits.max_clients_per_uid
        ))
    } else {
        None
    }
}

struct Pending<T> {
    ticket: u64,
    bucket: Bucket,
    value: T,
}

/// The connections waiting for their first request, bounded: a new one
/// always gets in, by evicting the oldest of the bucket with the most.
pub struct PendingPool<T> {
    cap: usize,
    next: u64,
    entries: Vec<Pending<T>>,
}

impl<T> PendingPool<T> {
    pub fn new(cap: usize) -> Self {
        Self {
            cap: cap.max(1),
            next: 0,
            entries: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Adds a connection; returns its ticket and the one evicted to make room.
    pub fn insert(&mut self, bucket: Bucket, value: T) -> (u64, Option<T>) {
        let evicted = (self.entries.len() >= self.cap)
            .then(|| self.victim())
            .flatten()
            .map(|k| self.entries.remove(k).value);
        self.next += 1;
        self.entries.push(Pending {
            ticket: self.next,
            bucket,
            value,
        });
        (self.next, evicted)
    }

    /// The oldest entry of the bucket with the most entries (entries are in
    /// ticket order; a tie goes to the bucket whose oldest is oldest).
    fn victim(&self) -> Option<usize> {
        let count = |b: Bucket| self.entries.iter().filter(|e| e.bucket == b).count();
        let most = self.entries.iter().map(|e| count(e.bucket)).max()?;
        self.entries.iter().position(|e| count(e.bucket) == most)
    }

    /// The connection with `ticket` left the pool (admitted or closed).
    pub fn remove(&mut self, ticket: u64) -> Option<T> {
        let k = self.entries.iter().position(|e| e.ticket == ticket)?;
        Some(self.entries.remove(k).value)
    }
}

/// Wrong TCP tokens, rate-limited (the generic cell rate algorithm on one
/// atomic): `burst` failures at once, then one per `interval`; while
/// limited, every `auth` is refused without comparing the token, so
/// guessing takes a lifetime. (A local user can keep TCP clients out this
/// way; the Unix socket, and its e-stop, are untouched.)
pub struct AuthLimiter {
    epoch: Instant,
    /// The theoretical arrival time of the next allowed failure (ms from `epoch`).
    tat_ms: AtomicU64,
    interval_ms: u64,
    burst_ms: u64,
}

impl AuthLimiter {
    pub fn new(limits: &Limits) -> Self {
        let interval_ms = limits.auth_failure_interval.as_millis().max(1) as u64;
        Self {
            epoch: Instant::now(),
            tat_ms: AtomicU64::new(0),
            interval_ms,
            burst_ms: interval_ms * u64::from(limits.auth_failure_burst.max(1) - 1),
        }
    }

    fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    /// `Err(wait)` while too many tokens were wrong.
    pub fn check(&self) -> Result<(), Duration> {
        let now = self.now_ms();
        let tat = self.tat_ms.load(Ordering::SeqCst);
        match tat.checked_sub(now + self.burst_ms) {
            Some(wait) if wait > 0 => Err(Duration::from_millis(wait)),
            _ => Ok(()),
        }
    }

    /// A wrong token.
    pub fn failed(&self) {
        let now = self.now_ms();
        let _ = self
            .tat_ms
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |tat| {
                Some(tat.max(now) + self.interval_ms)
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_pool_evicts_the_oldest_of_the_busiest_uid() {
        let mut p = PendingPool::new(4);
        for k in 0..3 {
            assert!(p.insert(Bucket::Uid(666), k).1.is_none());
        }
        assert!(p.insert(Bucket::Uid(1000), 10).1.is_none());
        // Full: the hostile uid's oldest goes, not the operator's.
        assert_eq!(p.insert(Bucket::Uid(1000), 11).1, Some(0));
        assert_eq!(p.insert(Bucket::Uid(1000), 12).1, Some(1));
        // Now 666 has one, 1000 three: 1000's oldest goes.
        assert_eq!(p.insert(Bucket::Uid(666), 3).1, Some(10));
        assert_eq!(p.len(), 4);
        let (t, _) = p.insert(Bucket::Tcp, 20);
        assert_eq!(p.remove(t), Some(20));
        assert_eq!(p.remove(t), None);
    }

    #[test]
    fn admission_counts_the_total_and_each_uid() {
        let l = Limits {
            max_clients: 3,
            max_clients_per_uid: 2,
            ..Limits::default()
        };
        let a = Bucket::Uid(1);
        assert!(refusal(&l, &[a], a).is_none());
        assert!(refusal(&l, &[a, a], a).unwrap().contains("uid 1"));
        assert!(refusal(&l, &[a, a], Bucket::Tcp).is_none());
        assert!(refusal(&l, &[a, a, Bucket::Tcp], Bucket::Uid(2))
            .unwrap()
            .contains("at most 3"));
    }

    #[test]
    fn wrong_tokens_are_allowed_in_a_burst_then_one_per_interval() {
        let l = Limits {
            auth_failure_burst: 3,
            auth_failure_interval: Duration::from_secs(60),
            ..Limits::default()
        };
        let a = AuthLimiter::new(&l);
        for _ in 0..3 {
            assert!(a.check().is_ok());
            a.failed();
        }
        let wait = a.check().unwrap_err();
        assert!(
            wait > Duration::from_secs(50) && wait <= Duration::from_secs(60),
            "{wait:?}"
        );
    }
}
