//! CPU affinity for a real-time host. With `[realtime] cpu = N` the loop's
//! thread runs on CPU N ([`pin_current_thread`], from `rt::apply_realtime`)
//! and every other thread of the daemon (logger, telemetry, the API's
//! accept loop and client threads) is kept off it
//! ([`keep_current_thread_off`], inherited by the threads spawned after
//! it): LinuxCNC's advice of a CPU of its own for the servo thread, so a
//! busy API never preempts a tick or pollutes its caches.

use std::io;

/// The calling thread's allowed CPUs.
fn current_set() -> io::Result<libc::cpu_set_t> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set that the call fills.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(set)
    }
}

fn set_current(set: &libc::cpu_set_t) -> io::Result<()> {
    // SAFETY: `set` is a valid cpu_set_t of the size passed.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

fn check_index(cpu: usize) -> io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("CPU {cpu} is beyond CPU_SETSIZE"),
        ));
    }
    Ok(())
}

/// Runs the calling thread on `cpu` only.
pub fn pin_current_thread(cpu: usize) -> io::Result<()> {
    check_index(cpu)?;
    // SAFETY: a zeroed cpu_set_t is a valid empty set; the index is checked.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    unsafe { libc::CPU_SET(cpu, &mut set) };
    set_current(&set)
}

/// Removes `cpu` from the calling thread's allowed CPUs (and so from those
/// of every thread it spawns afterwards). Refused, leaving the affinity as
/// it was, when no other CPU would remain.
pub fn keep_current_thread_off(cpu: usize) -> io::Result<()> {
    check_index(cpu)?;
    let mut set = current_set()?;
    // SAFETY: the index is checked against CPU_SETSIZE.
    unsafe { libc::CPU_CLR(cpu, &mut set) };
    if unsafe { libc::CPU_COUNT(&set) } == 0 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("CPU {cpu} is the only one this process may use"),
        ));
    }
    set_current(&set)
}

/// Whether the calling thread may run on `cpu`.
pub fn current_thread_may_use(cpu: usize) -> io::Result<bool> {
    check_index(cpu)?;
    let set = current_set()?;
    // SAFETY: the index is checked against CPU_SETSIZE.
    Ok(unsafe { libc::CPU_ISSET(cpu, &set) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_kept_off_a_cpu_does_not_use_it_and_its_children_inherit_that() {
        std::thread::spawn(|| {
            let allowed: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| current_thread_may_use(c).unwrap())
                .collect();
            let cpu = allowed[0];
            if allowed.len() < 2 {
                // One CPU: keeping off it must be refused and change nothing.
                assert!(keep_current_thread_off(cpu).is_err());
                assert!(current_thread_may_use(cpu).unwrap());
                return;
            }
            keep_current_thread_off(cpu).unwrap();
            assert!(!current_thread_may_use(cpu).unwrap());
            assert!(current_thread_may_use(allowed[1]).unwrap());
            let child = std::thread::spawn(move || current_thread_may_use(cpu).unwrap());
            assert!(!child.join().unwrap(), "a spawned thread inherits the mask");
            // The loop's thread may still be pinned onto the excluded CPU.
            pin_current_thread(cpu).unwrap();
            assert!(current_thread_may_use(cpu).unwrap());
            assert!(!current_thread_may_use(allowed[1]).unwrap());
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_cpu_index_beyond_the_set_is_refused() {
        assert!(pin_current_thread(usize::MAX).is_err());
        assert!(keep_current_thread_off(100_000).is_err());
    }
}
