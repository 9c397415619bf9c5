//! A Unix `SOCK_SEQPACKET` socket, the virtual DAQ's transport: connection
//! oriented (a peer's death is an end of file, its restart a new
//! connection), with message boundaries kept (one `send` is one `recv`), and
//! neither allocation nor copying beyond the caller's fixed buffers. The
//! standard library has stream and datagram Unix sockets only, so this is a
//! thin safe wrapper over `libc`.

use std::ffi::OsStr;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::os::unix::ffi::OsStrExt;
use std::path::Path;
use std::time::Duration;

/// What a non-blocking receive found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Received {
    /// One message of this many bytes.
    Message(usize),
    /// Nothing queued.
    Empty,
    /// The peer closed the connection (or died).
    Closed,
}

/// One end of a connected `SOCK_SEQPACKET` socket, or a listening one.
#[derive(Debug)]
pub struct SeqPacket {
    fd: OwnedFd,
}

fn check(rc: libc::c_int) -> io::Result<libc::c_int> {
    if rc < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(rc)
    }
}

fn socket_address(path: &Path) -> io::Result<(libc::sockaddr_un, libc::socklen_t)> {
    // SAFETY: sockaddr_un is plain old data; all zeroes is a valid value.
    let mut addr: libc::sockaddr_un = unsafe { std::mem::zeroed() };
    addr.sun_family = libc::AF_UNIX as libc::sa_family_t;
    let bytes = OsStr::as_bytes(path.as_os_str());
    if bytes.len() >= addr.sun_path.len() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "the socket path {} is longer than the {} bytes a Unix socket allows",
                path.display(),
                addr.sun_path.len() - 1
            ),
        ));
    }
    for (dst, &src) in addr.sun_path.iter_mut().zip(bytes) {
        *dst = src as libc::c_char;
    }
    let len = std::mem::size_of::<libc::sa_family_t>() + bytes.len() + 1;
    Ok((addr, len as libc::socklen_t))
}

fn new_socket() -> io::Result<OwnedFd> {
    // SAFETY: plain syscall; a non-negative result is a fresh descriptor we own.
    let fd = check(unsafe {
        libc::socket(libc::AF_UNIX, libc::SOCK_SEQPACKET | libc::SOCK_CLOEXEC, 0)
    })?;
    // SAFETY: `fd` was just returned by socket() and is owned by no one else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

impl SeqPacket {
    /// Listens on `path` (non-blocking accepts). The caller removes a stale file first.
    pub fn listen(path: &Path) -> io::Result<Self> {
        let fd = new_socket()?;
        let (addr, len) = socket_address(path)?;
        // SAFETY: `addr` is a valid sockaddr_un of `len` bytes.
        check(unsafe {
            libc::bind(
                fd.as_raw_fd(),
                (&addr as *const libc::sockaddr_un).cast(),
                len,
            )
        })?;
        // SAFETY: plain syscall on our descriptor.
        check(unsafe { libc::listen(fd.as_raw_fd(), 4) })?;
        let s = Self { fd };
        s.set_nonblocking()?;
        Ok(s)
    }

    /// Connects to the server listening on `path`.
    pub fn connect(path: &Path) -> io::Result<Self> {
        let fd = new_socket()?;
        let (addr, len) = socket_address(path)?;
        // SAFETY: `addr` is a valid sockaddr_un of `len` bytes.
        check(unsafe {
            libc::connect(
                fd.as_raw_fd(),
                (&addr as *const libc::sockaddr_un).cast(),
                len,
            )
        })?;
        Ok(Self { fd })
    }

    /// A waiting connection, if any (the listener is non-blocking); the
    /// accepted socket is non-blocking too.
    pub fn accept(&self) -> io::Result<Option<Self>> {
        // SAFETY: null address pointers are allowed; the result is a fresh descriptor.
        let rc = unsafe {
            libc::accept4(
                self.fd.as_raw_fd(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                libc::SOCK_CLOEXEC | libc::SOCK_NONBLOCK,
            )
        };
        if rc < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => Ok(None),
                _ => Err(e),
            };
        }
        // SAFETY: `rc` was just returned by accept4 and is owned by no one else.
        Ok(Some(Self {
            fd: unsafe { OwnedFd::from_raw_fd(rc) },
        }))
    }

    fn set_nonblocking(&self) -> io::Result<()> {
        // SAFETY: plain fcntl calls on our descriptor.
        let flags = check(unsafe { libc::fcntl(self.fd.as_raw_fd(), libc::F_GETFL) })?;
        check(unsafe {
            libc::fcntl(self.fd.as_raw_fd(), libc::F_SETFL, flags | libc::O_NONBLOCK)
        })?;
        Ok(())
    }

    /// The peer's process id (`SO_PEERCRED`), if the kernel tells.
    pub fn peer_pid(&self) -> Option<i32> {
        // SAFETY: a zeroed ucred is valid; getsockopt writes at most `len` bytes into it.
        let mut cred: libc::ucred = unsafe { std::mem::zeroed() };
        let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
        let rc = unsafe {
            libc::getsockopt(
                self.fd.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_PEERCRED,
                (&mut cred as *mut libc::ucred).cast(),
                &mut len,
            )
        };
        (rc == 0).then_some(cred.pid)
    }

    /// Sends one message without blocking. `Ok(false)`: the peer's queue
    /// is full (it is not reading), the message was not sent.
    pub fn send(&self, msg: &[u8]) -> io::Result<bool> {
        // SAFETY: `msg` is valid for `msg.len()` bytes. MSG_NOSIGNAL: a dead
        // peer is EPIPE, not a SIGPIPE that would kill this process.
        let rc = unsafe {
            libc::send(
                self.fd.as_raw_fd(),
                msg.as_ptr().cast(),
                msg.len(),
                libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
            )
        };
        if rc < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::WouldBlock => Ok(false),
                _ => Err(e),
            };
        }
        Ok(true)
    }

    /// Sends nothing more: the peer reads what was sent, then the end.
    pub fn shutdown_write(&self) -> io::Result<()> {
        // SAFETY: plain syscall on an open descriptor.
        let rc = unsafe { libc::shutdown(self.fd.as_raw_fd(), libc::SHUT_WR) };
        if rc < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }

    /// Receives one message without blocking. A message longer than `buf`
    /// is cut to it (and reported with its full length by the kernel: the
    /// caller's size check refuses it).
    pub fn try_recv(&self, buf: &mut [u8]) -> io::Result<Received> {
        // SAFETY: `buf` is valid for writes of `buf.len()` bytes. MSG_TRUNC
        // makes the result the message's real length.
        let rc = unsafe {
            libc::recv(
                self.fd.as_raw_fd(),
                buf.as_mut_ptr().cast(),
                buf.len(),
                libc::MSG_DONTWAIT | libc::MSG_TRUNC,
            )
        };
        if rc < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => Ok(Received::Empty),
                io::ErrorKind::ConnectionReset | io::ErrorKind::BrokenPipe => Ok(Received::Closed),
                _ => Err(e),
            };
        }
        Ok(match rc {
            0 => Received::Closed,
            n => Received::Message(n as usize),
        })
    }

    /// Waits up to `timeout` for a message (or the peer's end) to be ready.
    /// `Ok(false)`: the time ran out.
    pub fn wait_readable(&self, timeout: Duration) -> io::Result<bool> {
        self.wait_for(libc::POLLIN, timeout)
    }

    /// Waits up to `timeout` for room in the peer's queue (a Unix
    /// datagram-style queue holds `net.unix.max_dgram_qlen` messages, 10 by
    /// default). `Ok(false)`: the time ran out.
    pub fn wait_writable(&self, timeout: Duration) -> io::Result<bool> {
        self.wait_for(libc::POLLOUT, timeout)
    }

    fn wait_for(&self, events: libc::c_short, timeout: Duration) -> io::Result<bool> {
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        let mut pfd = libc::pollfd {
            fd: self.fd.as_raw_fd(),
            events,
            revents: 0,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::Interrupted => Ok(false),
                _ => Err(e),
            };
        }
        Ok(rc > 0)
    }
}

impl AsRawFd for SeqPacket {
    fn as_raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}
