//! A batch worker's own thread for its simulations, at a lower CPU priority than the rest of
//! the gateway.
//!
//! A batch simulation is pure CPU for milliseconds to seconds. On the shared blocking pool it
//! competed as an equal with the store's writer, the HTTP tasks and an unpinned rig's loop,
//! and every job then waited for the writer twice (its record stored, its end stored) behind
//! the very simulations it was feeding (issue 30). Here each batch worker simulates on a
//! thread of its own whose nice value is `batch_nice` (default 3) above the gateway's: when
//! the CPU is short, the scheduler gives it a smaller share than the writer, the requests and
//! a loop without real-time scheduling (nice 3 weighs 526 against a normal thread's 1 024, so
//! about half; this is a share, not precedence), and a woken writer does not wait behind it
//! for long; when the CPU is not short, the simulations run as fast as before. Too nice costs
//! throughput: the writer then commits each job's writes alone instead of grouping them
//! (BENCHMARKS.md, issue 30: 10 lost a quarter of the jobs/s, 3 none measurable). A thread of
//! its own because a pool's threads are shared with work that must keep the normal priority,
//! and an unprivileged thread that lowers its priority cannot raise it again.

use std::sync::mpsc;

use tokio::sync::oneshot;

type Work = Box<dyn FnOnce() + Send>;

/// Why a simulation sent to the thread gave no result.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(super) enum SimError {
    #[error("the simulation panicked: {0}")]
    Panicked(String),
    /// The thread ended (it never does while its `SimThread` lives: a panic is caught).
    #[error("the simulation's thread is gone")]
    Gone,
}

/// One worker's simulation thread; it ends when this is dropped.
#[derive(Debug)]
pub(super) struct SimThread {
    work: mpsc::Sender<Work>,
}

impl SimThread {
    /// Starts the thread; `None` (logged) if the system refuses one, and the caller then
    /// runs its simulations on the blocking pool.
    /// `nice` is added to the gateway's nice value (capped at 19, the lowest priority).
    pub(super) fn spawn(name: String, nice: i32) -> Option<Self> {
        let (work, inbox) = mpsc::channel::<Work>();
        let made = std::thread::Builder::new().name(name).spawn(move || {
            lower_own_priority(nice);
            while let Ok(w) = inbox.recv() {
                w();
            }
        });
        match made {
            Ok(_) => Some(Self { work }),
            Err(e) => {
                tracing::error!(error = %e, "no thread of its own for a batch worker; it uses the blocking pool");
                None
            }
        }
    }

    /// Runs `f` on this thread and waits for it; `Err` with the panic's message if it
    /// panicked (the thread lives on for the next job).
    pub(super) async fn run<R: Send + 'static>(&self, f: impl FnOnce() -> R + Send + 'static) -> Result<R, SimError> {
        let (tx, rx) = oneshot::channel();
        let w: Work = Box::new(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
                .map_err(|p| SimError::Panicked(panic_message(&*p)));
            let _ = tx.send(r);
        });
        if self.work.send(w).is_err() {
            return Err(SimError::Gone);
        }
        rx.await.unwrap_or(Err(SimError::Gone))
    }
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".into())
}

/// This thread's nice value (Linux keeps one per thread).
pub(crate) fn own_nice() -> Option<i32> {
    // SAFETY: getpriority reads the calling thread's nice value; -1 is also a valid value,
    // so errno tells the two apart.
    unsafe {
        *libc::__errno_location() = 0;
        let n = libc::getpriority(libc::PRIO_PROCESS as _, 0);
        (n != -1 || *libc::__errno_location() == 0).then_some(n)
    }
}

/// Raises this thread's nice value by `by`; always allowed, as it only lowers priority.
fn lower_own_priority(by: i32) {
    if by == 0 {
        return;
    }
    let Some(now) = own_nice() else {
        tracing::warn!(error = %std::io::Error::last_os_error(), "a batch worker's thread keeps the normal priority");
        return;
    };
    let to = (now + by).min(19);
    // SAFETY: setpriority on the calling thread (who = 0), with a value in range.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS as _, 0, to) } != 0 {
        tracing::warn!(error = %std::io::Error::last_os_error(), "a batch worker's thread keeps the normal priority");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_simulation_thread_runs_nicer_and_outlives_a_panic() {
        let base = own_nice().expect("the test thread's nice value");
        let t = SimThread::spawn("batch-sim-test".into(), 10).expect("a thread");
        let (nice, name) = t.run(|| (own_nice(), std::thread::current().name().map(str::to_owned))).await.expect("ran");
        assert_eq!(nice, Some((base + 10).min(19)), "the thread is niced above the gateway");
        assert_eq!(name.as_deref(), Some("batch-sim-test"));
        assert_eq!(own_nice(), Some(base), "the caller's priority is untouched");
        let e = t.run(|| -> u32 { panic!("the model blew up") }).await.unwrap_err();
        assert_eq!(e, SimError::Panicked("the model blew up".into()));
        assert_eq!(t.run(|| 7).await, Ok(7), "the thread serves the next job after a panic");
        let same = SimThread::spawn("batch-sim-test".into(), 0).expect("a thread");
        assert_eq!(same.run(own_nice).await, Ok(Some(base)), "batch_nice = 0 keeps the gateway's priority");
    }
}
