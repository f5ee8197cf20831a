//! The loop's dedicated std thread: real-time scheduling if the OS allows it, memory locked,
//! absolute-deadline sleeps, and a safe stop before it exits.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use super::backend::Pacing;
use super::clock::Clock;
use super::messages::RtSched;
use super::rtloop::RtLoop;

/// How to start the thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ThreadConfig {
    /// SCHED_FIFO priority (1..=99); None: do not ask for real-time scheduling.
    pub fifo_priority: Option<i32>,
    pub lock_memory: bool,
    /// Pin the thread to this CPU (e.g. an isolated core); None: let the OS choose.
    pub cpu: Option<usize>,
}

impl Default for ThreadConfig {
    fn default() -> Self {
        Self { fifo_priority: Some(50), lock_memory: true, cpu: None }
    }
}

fn errno_text(e: i32) -> &'static str {
    match e {
        libc::EPERM => "EPERM: not permitted (needs CAP_SYS_NICE / an rtprio limit)",
        libc::EINVAL => "EINVAL: invalid priority",
        libc::ENOMEM => "ENOMEM: over the memlock limit (needs CAP_IPC_LOCK / a memlock limit)",
        libc::EAGAIN => "EAGAIN: not enough memory to lock",
        _ => "failed",
    }
}

/// Asks for SCHED_FIFO and mlockall for the calling thread; reports what it got.
pub fn make_realtime(cfg: &ThreadConfig) -> RtSched {
    let mut st = RtSched { applied: true, ..RtSched::default() };
    if let Some(cpu) = cfg.cpu {
        // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes inside it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            st.pinned = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0;
        }
    }
    if let Some(prio) = cfg.fifo_priority {
        let param = libc::sched_param { sched_priority: prio };
        // SAFETY: plain syscall on the calling thread with a valid sched_param.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            st.fifo = true;
            st.priority = prio;
        } else {
            st.fifo_error = Some(errno_text(std::io::Error::last_os_error().raw_os_error().unwrap_or(0)));
        }
    }
    if cfg.lock_memory {
        // SAFETY: plain syscall.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            st.mlock = true;
        } else {
            st.mlock_error = Some(errno_text(std::io::Error::last_os_error().raw_os_error().unwrap_or(0)));
        }
    }
    st
}

/// A running loop thread.
#[derive(Debug)]
pub struct RtThread<C: Clock + 'static> {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<RtLoop<C>>>,
}

impl<C: Clock + 'static> RtThread<C> {
    /// Starts the loop on its own thread.
    pub fn spawn(mut lp: RtLoop<C>, cfg: ThreadConfig) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new().name("rt-loop".into()).spawn(move || {
            let st = make_realtime(&cfg);
            // A clock that spins before each deadline does so only on a core of its own.
            lp.clock_mut().pinned(cfg.cpu.is_some() && st.pinned);
            lp.set_rt_status(st);
            run(&mut lp, &flag);
            lp
        })?;
        Ok(Self { stop, handle: Some(handle) })
    }

    /// Stops the loop (safely: a running experiment is aborted and the arm brought to rest
    /// first) and returns it.
    pub fn stop(mut self) -> RtLoop<C> {
        self.stop.store(true, Ordering::Release);
        self.handle.take().expect("joined once").join().expect("the loop thread does not panic")
    }
}

impl<C: Clock + 'static> Drop for RtThread<C> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The thread body.
fn run<C: Clock>(lp: &mut RtLoop<C>, stop: &AtomicBool) {
    loop {
        if stop.load(Ordering::Acquire) {
            lp.begin_shutdown();
            if lp.quiescent() {
                break;
            }
        }
        match lp.pacing() {
            Pacing::Paced => {
                if let Some(d) = lp.next_deadline() {
                    lp.clock().sleep_until(d);
                }
            }
            Pacing::Unpaced if lp.quiescent() => {
                // Nothing to hurry for: idle ticks of an unpaced backend keep the 2 ms period
                // (a real-time thread must not spin through it; a pinned loop's clock spins
                // only its last `spin_us`, on a core of its own).
                lp.clock().sleep_until(lp.clock().now_ns() + super::rtloop::TICK_NS);
            }
            Pacing::Unpaced => {
                // Batch simulation: no arm waits, so wait for room instead of failing a record.
                while lp.sample_room() < 64 && !stop.load(Ordering::Acquire) {
                    std::thread::sleep(std::time::Duration::from_micros(200));
                }
            }
            Pacing::External => {}
        }
        let wake = lp.clock().now_ns();
        lp.step(wake);
    }
}
