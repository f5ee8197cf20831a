//! `rig-gateway check-rt`: can this host give the loop thread what a real rig needs
//! (SCHED_FIFO, locked memory, a quiet core), and what to change if not. [`HostFacts::probe`]
//! reads the facts (it tries, on a scratch thread, what the loop thread will do);
//! [`assess`] turns them into verdicts with advice, and is tested on made-up facts.

use serde::Serialize;

/// What the host says about itself.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct HostFacts {
    /// `sched_setscheduler(SCHED_FIFO, prio)` worked on a scratch thread.
    pub fifo_ok: bool,
    pub fifo_error: Option<String>,
    /// RLIMIT_RTPRIO (soft), `None` = unlimited.
    pub rtprio_limit: Option<u64>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` worked (undone at once).
    pub mlock_ok: bool,
    pub mlock_error: Option<String>,
    /// RLIMIT_MEMLOCK (soft), bytes, `None` = unlimited.
    pub memlock_limit: Option<u64>,
    /// `/sys/devices/system/cpu/isolated` (e.g. "3" or "2-3"), empty when none.
    pub isolated_cpus: String,
    /// `nohz_full=` from the kernel command line, if any.
    pub nohz_full: Option<String>,
    pub cpus: usize,
    /// PREEMPT_RT kernel (`/sys/kernel/realtime` = 1, or "PREEMPT_RT" in the version).
    pub preempt_rt: bool,
    pub kernel: String,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (-1: RT throttling off).
    pub rt_runtime_us: Option<i64>,
    /// cpufreq governor of cpu0, if the host exposes one.
    pub governor: Option<String>,
}

/// One check's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    Warn,
    Fail,
}

/// One line of the report.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub status: Status,
    pub found: String,
    /// What to change (empty when nothing).
    pub advice: String,
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok().map(|s| s.trim().to_string())
}

fn limit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes one rlimit.
    let rc = unsafe { libc::getrlimit(resource, &mut r) };
    if rc != 0 || r.rlim_cur == libc::RLIM_INFINITY {
        None
    } else {
        Some(r.rlim_cur)
    }
}

impl HostFacts {
    /// Reads the facts of this host; tries SCHED_FIFO on a scratch thread and mlockall
    /// (undone at once).
    pub fn probe(priority: i32) -> Self {
        let (fifo_ok, fifo_error) = std::thread::spawn(move || {
            let p = libc::sched_param { sched_priority: priority };
            // SAFETY: plain syscall on the calling (scratch) thread.
            let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
            if rc == 0 {
                (true, None)
            } else {
                (false, Some(std::io::Error::last_os_error().to_string()))
            }
        })
        .join()
        .unwrap_or((false, Some("the probe thread failed".into())));
        // SAFETY: plain syscalls; the lock is released right after.
        let (mlock_ok, mlock_error) = unsafe {
            if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0 {
                libc::munlockall();
                (true, None)
            } else {
                (false, Some(std::io::Error::last_os_error().to_string()))
            }
        };
        let cmdline = read("/proc/cmdline").unwrap_or_default();
        let kernel = read("/proc/sys/kernel/version").unwrap_or_default();
        let release = read("/proc/sys/kernel/osrelease").unwrap_or_default();
        Self {
            fifo_ok,
            fifo_error,
            rtprio_limit: limit(libc::RLIMIT_RTPRIO),
            mlock_ok,
            mlock_error,
            memlock_limit: limit(libc::RLIMIT_MEMLOCK),
            isolated_cpus: read("/sys/devices/system/cpu/isolated").unwrap_or_default(),
            nohz_full: cmdline.split_whitespace().find_map(|w| w.strip_prefix("nohz_full=")).map(str::to_string),
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            preempt_rt: read("/sys/kernel/realtime").as_deref() == Some("1") || kernel.contains("PREEMPT_RT"),
            kernel: format!("{release} {kernel}").trim().to_string(),
            rt_runtime_us: read("/proc/sys/kernel/sched_rt_runtime_us").and_then(|s| s.parse().ok()),
            governor: read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor"),
        }
    }
}

/// The verdicts, in the order a reader should fix them.
pub fn assess(f: &HostFacts) -> Vec<Check> {
    let mut out = Vec::new();
    out.push(if f.fifo_ok {
        Check { name: "SCHED_FIFO", status: Status::Ok, found: "granted".into(), advice: String::new() }
    } else {
        Check {
            name: "SCHED_FIFO",
            status: Status::Fail,
            found: format!(
                "refused ({}); RLIMIT_RTPRIO {}",
                f.fifo_error.as_deref().unwrap_or("?"),
                f.rtprio_limit.map_or("unlimited".into(), |v| v.to_string())
            ),
            advice: "run the service with AmbientCapabilities=CAP_SYS_NICE and LimitRTPRIO=99 (systemd), or \
                     `rtprio 99` for its user in /etc/security/limits.d/"
                .into(),
        }
    });
    out.push(if f.mlock_ok {
        Check { name: "locked memory", status: Status::Ok, found: "mlockall works".into(), advice: String::new() }
    } else {
        Check {
            name: "locked memory",
            status: Status::Fail,
            found: format!(
                "mlockall refused ({}); RLIMIT_MEMLOCK {}",
                f.mlock_error.as_deref().unwrap_or("?"),
                f.memlock_limit.map_or("unlimited".into(), |v| format!("{v} B"))
            ),
            advice: "LimitMEMLOCK=infinity (systemd) or `memlock unlimited` in /etc/security/limits.d/, or \
                     CAP_IPC_LOCK"
                .into(),
        }
    });
    out.push(if !f.isolated_cpus.is_empty() {
        Check {
            name: "isolated core",
            status: Status::Ok,
            found: format!("isolated: {}", f.isolated_cpus),
            advice: "pin the loop there: `cpu = N` in the rig's [[rigs]] entry".into(),
        }
    } else {
        Check {
            name: "isolated core",
            status: Status::Warn,
            found: format!("none of {} CPUs is isolated", f.cpus),
            advice: if f.cpus >= 2 {
                format!(
                    "add isolcpus={last} nohz_full={last} rcu_nocbs={last} to the kernel command line and pin the \
                     loop to CPU {last}",
                    last = f.cpus - 1
                )
            } else {
                "a single CPU: the loop shares it with everything else; use a host with 2 or more".into()
            },
        }
    });
    out.push(Check {
        name: "PREEMPT_RT kernel",
        status: if f.preempt_rt { Status::Ok } else { Status::Warn },
        found: f.kernel.clone(),
        advice: if f.preempt_rt {
            String::new()
        } else {
            "a PREEMPT_RT kernel (Debian: linux-image-rt-amd64) cuts the worst-case wake-up latency".into()
        },
    });
    out.push(match f.rt_runtime_us {
        Some(-1) | None => Check {
            name: "RT throttling",
            status: Status::Ok,
            found: f.rt_runtime_us.map_or("unknown".into(), |v| v.to_string()),
            advice: String::new(),
        },
        Some(v) => Check {
            name: "RT throttling",
            status: Status::Ok,
            found: format!("sched_rt_runtime_us = {v}"),
            advice: "fine for a 2 ms loop that computes for microseconds; -1 only if a runaway RT task must \
                     not be throttled"
                .into(),
        },
    });
    if let Some(g) = &f.governor {
        out.push(Check {
            name: "CPU governor",
            status: if g == "performance" { Status::Ok } else { Status::Warn },
            found: g.clone(),
            advice: if g == "performance" {
                String::new()
            } else {
                "set the performance governor (cpupower frequency-set -g performance): frequency changes add latency"
                    .into()
            },
        });
    }
    out
}

/// The report as text lines, and whether the host can run a real rig (no `Fail`).
pub fn report(checks: &[Check]) -> (String, bool) {
    let mut s = String::new();
    for c in checks {
        let tag = match c.status {
            Status::Ok => "ok  ",
            Status::Warn => "warn",
            Status::Fail => "FAIL",
        };
        s.push_str(&format!("[{tag}] {:<18} {}\n", c.name, c.found));
        if !c.advice.is_empty() && c.status != Status::Ok {
            s.push_str(&format!("       -> {}\n", c.advice));
        }
    }
    let ok = checks.iter().all(|c| c.status != Status::Fail);
    s.push_str(if ok {
        "This host can run the loop of a real rig.\n"
    } else {
        "This host cannot give a real rig's loop real-time scheduling: fix the FAIL lines first.\n"
    });
    (s, ok)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_fail_with_advice_and_a_good_host_passes() {
        let bad = HostFacts {
            fifo_error: Some("Operation not permitted".into()),
            rtprio_limit: Some(0),
            mlock_error: Some("Cannot allocate memory".into()),
            memlock_limit: Some(65536),
            cpus: 2,
            ..HostFacts::default()
        };
        let checks = assess(&bad);
        let (text, ok) = report(&checks);
        assert!(!ok);
        assert!(text.contains("[FAIL] SCHED_FIFO"), "{text}");
        assert!(text.contains("LimitRTPRIO"), "{text}");
        assert!(text.contains("LimitMEMLOCK"), "{text}");
        assert!(text.contains("isolcpus=1"), "{text}");
        let good = HostFacts {
            fifo_ok: true,
            mlock_ok: true,
            isolated_cpus: "3".into(),
            cpus: 4,
            preempt_rt: true,
            governor: Some("performance".into()),
            ..HostFacts::default()
        };
        let (text, ok) = report(&assess(&good));
        assert!(ok, "{text}");
        assert!(!text.contains("warn"), "{text}");
    }

    #[test]
    fn probing_this_host_answers_every_check() {
        let f = HostFacts::probe(10);
        assert!(f.cpus >= 1);
        let checks = assess(&f);
        assert!(checks.len() >= 5);
        assert_eq!(f.fifo_ok, f.fifo_error.is_none());
    }
}
