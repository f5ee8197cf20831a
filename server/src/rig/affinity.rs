//! Keeps the gateway's own threads off the cores its rigs' loops are pinned to (`cpu = N`).
//!
//! A pinned loop is only as good as its core is quiet: the tokio workers, the blocking pool,
//! the drain threads, SQLite's and Zenoh's threads would otherwise all be free to run there,
//! and every one of them is a wake-up the loop may find its core busy with (the kernel
//! preempts a normal thread for a SCHED_FIFO one, but not inside its non-preemptible
//! sections, and not without the cache misses). `main` calls [`keep_off`] before the runtime
//! starts, so every thread the gateway makes inherits the narrower mask; a rig's loop thread
//! then sets its own mask to its one CPU (`rt_core::rt::thread::make_realtime`), which the
//! inherited mask does not limit. ARCHITECTURE.md, "The loop, pinned", has the measurement.

use std::io;

/// The CPUs the calling thread may run on.
pub fn allowed() -> io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity writes inside it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect())
    }
}

/// What [`keep_off`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeptOff {
    /// No CPU was reserved.
    Nothing,
    /// The calling thread now runs on these CPUs only.
    Narrowed(Vec<usize>),
    /// None of the reserved CPUs was in the thread's mask (an `isolcpus` core, a cpuset):
    /// nothing of the gateway runs there already.
    AlreadyOff,
    /// Keeping off them would leave no CPU (one core, or every core given to a loop): the
    /// mask is unchanged and the loops share their CPUs with the gateway's threads.
    NoneLeft,
}

/// Narrows the calling thread's CPUs (and so those of every thread it starts afterwards) to
/// those it has now minus `reserved`, unless that would leave none.
pub fn keep_off(reserved: &[usize]) -> io::Result<KeptOff> {
    if reserved.is_empty() {
        return Ok(KeptOff::Nothing);
    }
    let now = allowed()?;
    let left: Vec<usize> = now.iter().copied().filter(|c| !reserved.contains(c)).collect();
    if left.len() == now.len() {
        return Ok(KeptOff::AlreadyOff);
    }
    if left.is_empty() {
        return Ok(KeptOff::NoneLeft);
    }
    // SAFETY: as above; CPU_SET writes inside the set for CPUs below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in &left {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(KeptOff::Narrowed(left))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_a_thread_and_its_children_off_a_reserved_cpu() {
        // On a thread of its own, so that the test harness's threads keep their masks.
        std::thread::spawn(|| {
            let before = allowed().unwrap();
            assert!(!before.is_empty());
            assert_eq!(keep_off(&[]).unwrap(), KeptOff::Nothing, "nothing reserved, nothing changed");
            assert_eq!(keep_off(&[usize::MAX]).unwrap(), KeptOff::AlreadyOff, "a CPU not allowed here");
            assert_eq!(keep_off(&before).unwrap(), KeptOff::NoneLeft, "never leaves a thread with no CPU");
            assert_eq!(allowed().unwrap(), before);
            if before.len() < 2 {
                return; // one CPU: nothing can be kept off it (said, not skipped silently)
            }
            let reserved = before[before.len() - 1];
            let KeptOff::Narrowed(left) = keep_off(&[reserved]).unwrap() else { panic!("a CPU is kept off") };
            assert_eq!(left, before[..before.len() - 1]);
            assert_eq!(allowed().unwrap(), left);
            // A thread started afterwards inherits the narrower mask.
            let child = std::thread::spawn(allowed).join().unwrap().unwrap();
            assert_eq!(child, left);
            // ...and may still be pinned to the reserved CPU explicitly (the loop's own move).
            let pinned = std::thread::spawn(move || {
                rt_core::rt::thread::make_realtime(&rt_core::rt::thread::ThreadConfig {
                    fifo_priority: None,
                    lock_memory: false,
                    cpu: Some(reserved),
                });
                allowed().unwrap()
            })
            .join()
            .unwrap();
            assert_eq!(pinned, vec![reserved]);
        })
        .join()
        .unwrap();
    }
}
