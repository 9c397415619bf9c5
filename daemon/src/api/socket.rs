//! The Unix socket's file and its peers: where it lives, how it is made
//! (never over anything that is not a socket), who may reach it (the
//! file's group and mode), and who is on the other end (SO_PEERCRED,
//! SO_PEERGROUPS, the control group's rule).

use std::io;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};

/// `$XDG_RUNTIME_DIR/maglevd.sock`, or `/tmp/maglevd-$UID.sock` without one.
pub fn default_socket_path() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d).join("maglevd.sock"),
        // SAFETY: getuid(2) has no preconditions and cannot fail.
        _ => PathBuf::from(format!("/tmp/maglevd-{}.sock", unsafe { libc::getuid() })),
    }
}

/// A group resolved at startup (`getgrnam`): its id and listed members.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Group {
    pub name: String,
    pub gid: u32,
    pub members: Vec<String>,
}

/// Looks `name` up in the group database; an unknown name is an error
/// that says so in one sentence.
pub fn lookup_group(name: &str) -> io::Result<Group> {
    let bad = || {
        io::Error::new(
            io::ErrorKind::NotFound,
            format!("there is no group named `{name}` on this machine (--group)"),
        )
    };
    let c = std::ffi::CString::new(name).map_err(|_| bad())?;
    // SAFETY: getgrnam returns null or a pointer to a static entry, read at
    // once and copied; serve calls this before it starts any thread.
    unsafe {
        let g = libc::getgrnam(c.as_ptr());
        if g.is_null() {
            return Err(bad());
        }
        let mut members = Vec::new();
        let mut m = (*g).gr_mem;
        while !m.is_null() && !(*m).is_null() {
            members.push(std::ffi::CStr::from_ptr(*m).to_string_lossy().into_owned());
            m = m.add(1);
        }
        Ok(Group {
            name: name.to_string(),
            gid: (*g).gr_gid,
            members,
        })
    }
}

/// Whether a Unix peer may hold control under `--group`: root, or the
/// group among its primary and supplementary groups, or its user name in
/// the group's member list.
pub fn group_allows(
    group: &Group,
    uid: u32,
    gid: u32,
    supplementary: &[u32],
    user: Option<&str>,
) -> bool {
    uid == 0
        || gid == group.gid
        || supplementary.contains(&group.gid)
        || user.is_some_and(|u| group.members.iter().any(|m| m == u))
}

/// The peer's supplementary groups (Linux SO_PEERGROUPS), empty if refused.
pub fn peer_groups(s: &impl AsRawFd) -> Vec<u32> {
    const SO_PEERGROUPS: libc::c_int = 59;
    let mut groups = vec![0u32; 256];
    let mut len = (groups.len() * 4) as libc::socklen_t;
    // SAFETY: the buffer holds `len` bytes; the kernel writes at most that many.
    let r = unsafe {
        libc::getsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            SO_PEERGROUPS,
            groups.as_mut_ptr().cast(),
            &mut len,
        )
    };
    if r != 0 {
        return Vec::new();
    }
    groups.truncate(len as usize / 4);
    groups
}

/// The user name of `uid` (getpwuid_r), if it has one.
pub fn user_name(uid: u32) -> Option<String> {
    let mut buf = vec![0 as libc::c_char; 4096];
    // SAFETY: a zeroed passwd is valid; getpwuid_r writes into it and `buf`.
    let mut pw: libc::passwd = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::passwd = std::ptr::null_mut();
    let r = unsafe { libc::getpwuid_r(uid, &mut pw, buf.as_mut_ptr(), buf.len(), &mut out) };
    if r != 0 || out.is_null() || pw.pw_name.is_null() {
        return None;
    }
    // SAFETY: pw_name points into `buf`, NUL-terminated.
    Some(
        unsafe { std::ffi::CStr::from_ptr(pw.pw_name) }
            .to_string_lossy()
            .into_owned(),
    )
}

/// Makes way for the socket at `path`: nothing there, or a stale socket
/// that nobody answers on (removed). Anything else is refused and left
/// alone: a live server's socket, and any file that is not a socket (a
/// regular file, a directory, a symbolic link, even one to a socket).
pub fn clear_stale(path: &Path) -> io::Result<()> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    if !meta.file_type().is_socket() {
        let what = if meta.is_dir() {
            "a directory"
        } else if meta.file_type().is_symlink() {
            "a symbolic link"
        } else if meta.is_file() {
            "a regular file"
        } else {
            "not a socket"
        };
        return Err(io::Error::new(
            io::ErrorKind::AlreadyExists,
            format!(
                "{} exists and is {what}, not a socket; it is left as it is (choose another --socket, or remove it yourself)",
                path.display()
            ),
        ));
    }
    if std::os::unix::net::UnixStream::connect(path).is_ok() {
        return Err(io::Error::new(
            io::ErrorKind::AddrInUse,
            format!("another server answers on {}", path.display()),
        ));
    }
    // A stale socket left by a server that died.
    std::fs::remove_file(path)
}

/// Binds the socket at `path` (after [`clear_stale`]), mode 0660, with
/// its group set to `gid` when given (`--group`): the owner and the group
/// may connect, nobody else. The socket is made in a private folder (mode
/// 0700) beside `path`, given its group and mode there, and only then
/// hard-linked into place (`link` refuses to replace anything), so it is
/// never reachable with other permissions and never lands on a file that
/// appeared meanwhile.
pub fn bind(path: &Path, gid: Option<u32>) -> io::Result<std::os::unix::net::UnixListener> {
    use std::os::unix::fs::DirBuilderExt;
    clear_stale(path)?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir)?;
    let private = dir.join(format!(".maglevd-bind-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&private);
    std::fs::DirBuilder::new().mode(0o700).create(&private)?;
    let made = private.join("s");
    let result = (|| {
        let listener = std::os::unix::net::UnixListener::bind(&made)?;
        if let Some(gid) = gid {
            let c = std::ffi::CString::new(made.as_os_str().as_bytes()).map_err(|_| {
                io::Error::new(io::ErrorKind::InvalidInput, "a NUL in the socket path")
            })?;
            // SAFETY: lchown on a NUL-terminated path; -1 keeps the owner.
            if unsafe { libc::lchown(c.as_ptr(), u32::MAX, gid) } != 0 {
                let e = io::Error::last_os_error();
                return Err(io::Error::new(
                    e.kind(),
                    format!("cannot give the socket to group {gid} (--group): {e}"),
                ));
            }
        }
        std::fs::set_permissions(&made, std::fs::Permissions::from_mode(0o660))?;
        std::fs::hard_link(&made, path).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!("cannot put the socket at {}: {e}", path.display()),
            )
        })?;
        Ok(listener)
    })();
    let _ = std::fs::remove_dir_all(&private);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_group_rule_admits_root_members_and_no_one_else() {
        let g = Group {
            name: "bench".into(),
            gid: 4242,
            members: vec!["ada".into()],
        };
        assert!(group_allows(&g, 0, 0, &[], None), "root");
        assert!(group_allows(&g, 1000, 4242, &[], None), "primary group");
        assert!(
            group_allows(&g, 1000, 100, &[27, 4242], None),
            "supplementary"
        );
        assert!(
            group_allows(&g, 1000, 100, &[], Some("ada")),
            "listed member"
        );
        assert!(!group_allows(&g, 1000, 100, &[27], Some("bob")), "outsider");
        assert!(!group_allows(&g, 1000, 100, &[], None), "outsider, no name");
    }

    #[test]
    fn group_lookup_finds_our_primary_group_and_names_an_unknown_one() {
        // SAFETY: getgid has no preconditions; getgrgid's static entry is copied at once.
        let (gid, name) = unsafe {
            let gid = libc::getgid();
            let g = libc::getgrgid(gid);
            assert!(!g.is_null(), "our primary group has an entry");
            (
                gid,
                std::ffi::CStr::from_ptr((*g).gr_name)
                    .to_string_lossy()
                    .into_owned(),
            )
        };
        assert_eq!(lookup_group(&name).unwrap().gid, gid);
        let e = lookup_group("no-such-group-maglevd").unwrap_err();
        assert_eq!(
            e.to_string(),
            "there is no group named `no-such-group-maglevd` on this machine (--group)"
        );
    }

    #[test]
    fn only_a_stale_socket_is_ever_removed() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("notes.txt");
        std::fs::write(&file, "keep me").unwrap();
        let e = clear_stale(&file).unwrap_err();
        assert!(
            e.to_string().contains("a regular file, not a socket"),
            "{e}"
        );
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
        let e = clear_stale(dir.path()).unwrap_err();
        assert!(e.to_string().contains("a directory"), "{e}");
        let stale = dir.path().join("s.sock");
        drop(std::os::unix::net::UnixListener::bind(&stale).unwrap());
        let link = dir.path().join("link.sock");
        std::os::unix::fs::symlink(&stale, &link).unwrap();
        assert!(clear_stale(&link)
            .unwrap_err()
            .to_string()
            .contains("symbolic link"));
        clear_stale(&stale).unwrap();
        assert!(!stale.exists());
        let live = dir.path().join("live.sock");
        let _l = std::os::unix::net::UnixListener::bind(&live).unwrap();
        assert!(clear_stale(&live)
            .unwrap_err()
            .to_string()
            .contains("answers"));
        assert!(live.exists());
    }
}
