//! Camera figures (issue 28). Prints a table; no assertions.
//!
//!     cargo bench -p server --bench camera -- [--seconds 10] [--viewers 50]
//!
//! Starts the release `rig-gateway` with its simulated rig's synthetic camera at 640x480,
//! 15 frames a second (JPEG, ~25 KB a frame), and opens MJPEG viewers
//! (`GET /api/v1/rigs/sim/camera`) from this process:
//! * frame-to-viewer latency: CLOCK_MONOTONIC when a part has arrived here minus the time
//!   stamped into the frame's pixels when it was drawn (read back from the image), one
//!   viewer, then `--viewers` at once;
//! * the gateway's CPU (utime + stime of its process, /proc) and bytes per viewer, with 0, 1,
//!   10 and `--viewers` viewers;
//! * the loop's wake-up latency (its /metrics histogram over each phase) with no viewer and
//!   with 10.
#![allow(clippy::print_stdout)]

mod support;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::StreamExt;
use support::*;

fn mono_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn cpu_ticks(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let rest = s.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    f.get(11).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
        + f.get(12).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
}

#[derive(Default)]
struct Seen {
    latency_ns: Vec<u64>,
    bytes: u64,
    frames: u64,
}

/// One viewer for `secs`: what it received.
async fn viewer(c: reqwest::Client, url: String, secs: u64, seen: Arc<Mutex<Seen>>, measure: bool) {
    let resp = c.get(&url).send().await.unwrap();
    let mut body = resp.bytes_stream();
    let mut p = server::MjpegParser::default();
    let end = Instant::now() + Duration::from_secs(secs);
    while Instant::now() < end {
        let Ok(Some(Ok(chunk))) = tokio::time::timeout(Duration::from_secs(5), body.next()).await else { break };
        let n = chunk.len() as u64;
        p.push(&chunk);
        let mut s = seen.lock().unwrap();
        s.bytes += n;
        while let Ok(Some(part)) = p.next_part() {
            let now = mono_ns();
            s.frames += 1;
            if measure {
                if let Ok((_, stamp)) = server::read_camera_stamp(&part) {
                    s.latency_ns.push(now.saturating_sub(stamp));
                }
            }
        }
    }
}

/// The loop's wake-up histogram (cumulative counts by upper bound, s).
async fn wake_histogram(admin: &reqwest::Client, base: &str) -> Vec<(f64, u64)> {
    let m = admin.get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    m.lines()
        .filter(|l| l.starts_with("rig_gateway_loop_wake_latency_seconds_bucket{rig=\"sim\""))
        .filter_map(|l| {
            let le = l.split("le=\"").nth(1)?.split('"').next()?;
            let le = if le == "+Inf" { f64::INFINITY } else { le.parse().ok()? };
            Some((le, l.rsplit(' ').next()?.parse().ok()?))
        })
        .collect()
}

/// The upper bound of the `q` quantile between two histograms, us.
fn quantile(before: &[(f64, u64)], after: &[(f64, u64)], q: f64) -> f64 {
    let d: Vec<(f64, u64)> = after.iter().zip(before).map(|(a, b)| (a.0, a.1.saturating_sub(b.1))).collect();
    let total = d.last().map_or(0, |x| x.1);
    d.iter().find(|(_, n)| *n as f64 >= q * total as f64).map_or(f64::NAN, |(le, _)| le * 1e6)
}

#[tokio::main]
async fn main() {
    let secs = arg("--seconds", 10);
    let many = arg("--viewers", 50) as usize;
    let gw = start("camera", "[[rigs]]\nid = \"sim\"\ncamera = \"synthetic\"\ncamera_fps = 15\n", &[]);
    let admin = client_with(&gw.token);
    let url = format!("{}/api/v1/rigs/sim/camera", gw.url);
    let pid = gw.pid();
    let hz = 100.0; // USER_HZ
                    // Wait for the camera.
    let t = Instant::now();
    while admin
        .get(format!("{}/api/v1/rigs/sim/camera/frame", gw.url))
        .send()
        .await
        .map(|r| r.status().as_u16())
        .unwrap_or(0)
        != 200
    {
        assert!(t.elapsed() < Duration::from_secs(30), "the camera never came up");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    println!("camera: synthetic 640x480, 15 frames/s, JPEG quality 80; {secs} s per phase\n");
    println!("| viewers | gateway CPU (% of a core) | CPU per viewer (%) | bytes/s per viewer | frames/s per viewer | latency p50 / p99 / max (ms) |");
    println!("|---|---|---|---|---|---|");
    let mut idle_cpu = 0.0;
    let mut wake = Vec::new();
    for n in [0usize, 1, 10, many] {
        let h0 = wake_histogram(&admin, &gw.url).await;
        let c0 = cpu_ticks(pid);
        let t0 = Instant::now();
        let seen = Arc::new(Mutex::new(Seen::default()));
        if n == 0 {
            tokio::time::sleep(Duration::from_secs(secs)).await;
        } else {
            let tasks: Vec<_> =
                (0..n).map(|i| tokio::spawn(viewer(admin.clone(), url.clone(), secs, seen.clone(), i < 10))).collect();
            for t in tasks {
                let _ = t.await;
            }
        }
        let wall = t0.elapsed().as_secs_f64();
        let cpu = (cpu_ticks(pid) - c0) as f64 / hz / wall * 100.0;
        let h1 = wake_histogram(&admin, &gw.url).await;
        if n == 0 || n == 10 {
            wake.push((n, quantile(&h0, &h1, 0.99), quantile(&h0, &h1, 0.999)));
        }
        if n == 0 {
            idle_cpu = cpu;
            println!("| 0 | {cpu:.1} | | | | |");
            continue;
        }
        let mut s = seen.lock().unwrap();
        let (bytes, frames) = (s.bytes as f64 / n as f64 / wall, s.frames as f64 / n as f64 / wall);
        let (p50, p99, max) = (pct(&mut s.latency_ns, 0.5), pct(&mut s.latency_ns, 0.99), pct(&mut s.latency_ns, 1.0));
        println!(
            "| {n} | {cpu:.1} | {:.2} | {:.0} | {frames:.1} | {p50:.1} / {p99:.1} / {max:.1} |",
            (cpu - idle_cpu) / n as f64,
            bytes
        );
    }
    println!("\nthe loop's wake-up latency (its histogram's bucket bounds, us):\n");
    println!("| viewers | p99 | p99.9 |");
    println!("|---|---|---|");
    for (n, p99, p999) in wake {
        println!("| {n} | <= {p99:.0} | <= {p999:.0} |");
    }
    stop(gw);
}
