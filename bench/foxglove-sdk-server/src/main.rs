//! The Foxglove SDK's `WebSocketServer` (0.30.3), fed like the gateway feeds its viewers: a
//! thread woken every 2 ms on an absolute CLOCK_MONOTONIC deadline (the rig loop's 500 Hz)
//! logs one telemetry frame per tick (a late wake-up skips the periods it missed, and `tick`
//! counts the ticks run, as the loop's does) on two raw channels, `/sim/json` (the gateway's JSON
//! frame, `"format": "json"`) and `/sim/binary` (its binary `RGT1` frame). Each frame's
//! `mono_ns` is the tick's wake time and `tick` counts every period, so the bench's client
//! measures latency and loss exactly as it does against the gateway.
//!
//!     foxglove-sdk-server --port 0 [--workers 2]
//!
//! Prints `listening PORT` on stdout once the server is up; runs until killed.

use std::io::Write;

use foxglove::{ChannelBuilder, PartialMetadata, WebSocketServer};

const PERIOD_NS: u64 = 2_000_000;

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: ts is a valid out-pointer for clock_gettime.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as _, tv_nsec: (deadline_ns % 1_000_000_000) as _ };
    // SAFETY: an absolute sleep on CLOCK_MONOTONIC with a valid timespec.
    unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

fn arg(name: &str, default: u64) -> u64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The gateway's JSON frame of one full-rate sample (`server/src/live/wire.rs`), same keys.
fn json_frame(tick: u64, mono: u64, out: &mut Vec<u8>) {
    out.clear();
    let t = tick as f64 * 0.002;
    let x = (t * 3.0).sin();
    let _ = write!(
        out,
        "{{\"type\":\"samples\",\"v\":1,\"rig\":\"sim\",\"stream\":\"full\",\"mono_ns\":{mono},\"samples\":[{{\
         \"tick\":{tick},\"experiment\":null,\"phase\":\"idle\",\"t\":{t},\"seq\":{tick},\"theta_t_ref\":null,\
         \"theta_m_ref\":null,\"theta_m\":{x},\"theta_t\":{},\"theta_t_est\":{},\"gamma_c\":{},\"voltage\":{},\"flags\":0}}]}}",
        x * 0.98,
        x * 0.97,
        x * 0.01,
        x * 2.5
    );
}

/// The gateway's binary frame of one full-rate sample: `RGT1`, kind 1, count, mono_ns, then
/// one 104-byte record.
fn binary_frame(tick: u64, mono: u64, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(b"RGT1");
    out.extend_from_slice(&[1, 0, 0, 0]);
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&mono.to_le_bytes());
    let t = tick as f64 * 0.002;
    out.extend_from_slice(&tick.to_le_bytes());
    out.extend_from_slice(&0u64.to_le_bytes());
    out.extend_from_slice(&[0; 8]);
    out.extend_from_slice(&t.to_le_bytes());
    out.extend_from_slice(&tick.to_le_bytes());
    for k in 0..7 {
        out.extend_from_slice(&((t * 3.0).sin() * f64::from(k)).to_le_bytes());
    }
    out.extend_from_slice(&[0; 8]);
}

fn main() {
    let port = arg("--port", 0) as u16;
    let workers = arg("--workers", 2) as usize;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(workers).enable_all().build().expect("runtime");
    let server = rt.block_on(async {
        WebSocketServer::new()
            .name("foxglove-sdk-server")
            .bind("127.0.0.1", port)
            .start()
            .await
            .expect("start the SDK server")
    });
    let json = ChannelBuilder::new("/sim/json").message_encoding("json").build_raw().expect("json channel");
    let binary = ChannelBuilder::new("/sim/binary").message_encoding("rgt1").build_raw().expect("binary channel");
    println!("listening {}", server.port());
    let _ = std::io::stdout().flush();
    // The publisher: the loop's period on an absolute deadline, skipping ahead if late.
    let mut next = monotonic_ns() + PERIOD_NS;
    let (mut j, mut b) = (Vec::with_capacity(512), Vec::with_capacity(128));
    let mut tick = 0u64;
    loop {
        sleep_until(next);
        let mono = monotonic_ns();
        tick += 1;
        let meta = PartialMetadata { log_time: Some(unix_ns()) };
        if json.has_sinks() {
            json_frame(tick, mono, &mut j);
            json.log_with_meta(&j, meta);
        }
        if binary.has_sinks() {
            binary_frame(tick, mono, &mut b);
            binary.log_with_meta(&b, meta);
        }
        next += PERIOD_NS;
        let now = monotonic_ns();
        if now > next + PERIOD_NS {
            let behind = (now - next) / PERIOD_NS;
            // As the rig loop does: the late periods are skipped, `tick` counts the ticks run.
            next += behind * PERIOD_NS;
        }
    }
}
