//! What the benches add to the tests' support (`tests/common`, included below, starts the
//! release binary and talks to it): arguments, percentiles, the loop's overruns, and the
//! search for the largest passing load.
#![allow(dead_code)]

#[path = "../../tests/common/mod.rs"]
pub mod common;
pub mod viewers;

#[allow(unused_imports)] // each bench uses some of them
pub use common::{client_with, free_port, submit, wait_done, Gateway};
use serde_json::json;

/// `--name VALUE` from the command line, or `default`.
pub fn arg(name: &str, default: u64) -> u64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// `--name VALUE` from the command line, as text.
pub fn sarg(name: &str) -> Option<String> {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1)).cloned()
}

/// CPU seconds (user + system) process `pid` has used so far (`/proc/PID/stat`).
pub fn cpu_s(pid: &str) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = s.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 (utime, stime), counted from 1 with pid and comm before ')'.
    let ticks: f64 = f.get(11..13).map_or(0.0, |v| v.iter().filter_map(|x| x.parse::<f64>().ok()).sum());
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// CPU seconds of each of `pid`'s threads now, by thread id: (name, seconds). A thread that
/// ended meanwhile is missing from a later call (its time is in [`cpu_s`] only).
pub fn thread_cpu_s(pid: &str) -> std::collections::HashMap<String, (String, f64)> {
    let mut out = std::collections::HashMap::new();
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return out };
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    for t in dir.flatten() {
        let tid = t.file_name().to_string_lossy().into_owned();
        let s = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
        let (Some(open), Some(close)) = (s.find('('), s.rfind(')')) else { continue };
        let name = s[open + 1..close].to_string();
        let f: Vec<&str> = s[close + 1..].split_whitespace().collect();
        let ticks: f64 = f.get(11..13).map_or(0.0, |v| v.iter().filter_map(|x| x.parse::<f64>().ok()).sum());
        out.insert(tid, (name, ticks / hz));
    }
    out
}

/// The bench binary's two roles: the driver, and (`--client`) its load in a process of its own.
pub fn driver_or_client(driver: fn(), client: fn()) {
    if std::env::args().any(|a| a == "--client") {
        client();
    } else {
        driver();
    }
}

/// The `q` quantile of `v` (ns), in ms; NaN if empty.
pub fn pct(v: &mut [u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1] as f64 / 1e6
}

/// Starts the release `rig-gateway` in a fresh directory named after the bench, with `toml`
/// as its config and `args`; the admin's token is the gateway's `token`.
pub fn start(name: &str, toml: &str, args: &[&str]) -> Gateway {
    let dir = common::temp_dir(&format!("{name}-bench"));
    let cfg = dir.join("gw.toml");
    std::fs::write(&cfg, toml).expect("write the config");
    let cfg = cfg.to_string_lossy().into_owned();
    let mut all = vec!["--config", cfg.as_str()];
    all.extend_from_slice(args);
    Gateway::start_quiet(&dir, &all)
}

/// Stops the gateway (SIGTERM) and removes its directory.
pub fn stop(gw: Gateway) {
    let dir = gw.dir.clone();
    let _ = gw.stop();
    let _ = std::fs::remove_dir_all(dir);
}

/// Submits an experiment on `rig` (realtime, `secs` long); its id.
pub async fn run_exp(c: &reqwest::Client, base: &str, rig: &str, secs: f64) -> i64 {
    submit(c, base, &json!({"rig": rig, "pacing": "realtime", "duration_s": secs})).await
}

/// The `sim` rig's loop overruns so far (an admin's client: /metrics).
pub async fn overruns(admin: &reqwest::Client, base: &str) -> u64 {
    let m = admin.get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    m.lines()
        .find(|l| l.starts_with("rig_gateway_loop_overruns_total{rig=\"sim\"}"))
        .and_then(|l| l.rsplit(' ').next()?.parse().ok())
        .unwrap_or(0)
}

/// The largest N that passes `probe`: N doubles from `start` until it fails (or would pass
/// `max`), then the gap is bisected down to `step`. (largest passing N, the smallest failing
/// one seen, if any).
pub async fn largest_passing<F, Fut>(start: u64, max: u64, step: u64, mut probe: F) -> (u64, Option<u64>)
where
    F: FnMut(u64) -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let (mut n, mut pass, mut fail) = (start, 0u64, None);
    loop {
        if probe(n).await {
            pass = n;
        } else {
            fail = Some(n);
            break;
        }
        if n * 2 > max {
            break;
        }
        n *= 2;
    }
    while let Some(f) = fail {
        if f - pass <= step {
            break;
        }
        let mid = (pass + f) / 2 / step * step;
        if probe(mid).await {
            pass = mid;
        } else {
            fail = Some(mid);
        }
    }
    (pass, fail)
}
