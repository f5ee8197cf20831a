//! The hardware path's latency on this machine, against a raw UDP ping-pong in the same run.
//!
//! A node thread (the emulator's arm behind the protocol, on its own 2 ms timer) sends a
//! measurement frame each period and waits for the answer. It talks first to a trivial echo
//! thread (receive, send a fixed command back: the anchor), then to the real loop: rt-core's
//! `RtLoop` on `HwBackend`, running the paper's experiment. Printed for both: the responder's
//! time from frame received to command sent (the gateway's is its `HwStats` histogram, the
//! echo's measured the same way), and the round trip the node sees.
//!
//! `cargo bench -p hw --bench link_latency [-- TICKS]` (default 5000 ticks per side).

#![allow(clippy::print_stdout)]

use std::net::UdpSocket;
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hw::emulator::{Emulator, EmulatorConfig};
use hw::link::{udp::UdpLink, wait_readable};
use hw::stats::{percentile, HwStats, LATENCY_BUCKETS};
use hw::{Calibration, HwBackend};
use rig_proto::link::Limits;
use rig_proto::Command;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rt::thread::{RtThread, ThreadConfig};
use rt_core::rt::{Experiment, LoopConfig, MonotonicClock, RtCommand, RtLoop};

fn hist() -> Vec<u64> {
    vec![0; LATENCY_BUCKETS]
}

fn record(h: &mut [u64], d: Duration) {
    let i = (d.as_micros() as usize).min(LATENCY_BUCKETS - 1);
    h[i] += 1;
}

fn line(name: &str, h: &[u64]) -> (u32, u32) {
    let p50 = percentile(h, 0.50).unwrap_or(0);
    let p99 = percentile(h, 0.99).unwrap_or(0);
    let max = h.iter().rposition(|&c| c > 0).map_or(0, |i| i + 1);
    let n: u64 = h.iter().sum();
    println!("{name:<44} n {n:>6}   p50 {p50:>4} us   p99 {p99:>4} us   max {max:>5} us");
    (p50, p99)
}

/// The node: `ticks` periods against whatever answers at `sock`'s peer; returns round trips.
fn node(sock: &UdpSocket, ticks: u64) -> (Vec<u64>, u64) {
    let mut emu = Emulator::new(EmulatorConfig::default()).expect("default emulator");
    let (mut out, mut ev) = (Vec::new(), Vec::new());
    let mut rtt = hist();
    let mut unanswered = 0;
    let mut buf = [0u8; 64];
    let period = Duration::from_millis(2);
    let mut next = Instant::now();
    for _ in 0..ticks {
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        next += period;
        out.clear();
        emu.tick(&mut out, &mut ev);
        let sent = Instant::now();
        for o in &out {
            let _ = sock.send(&o.bytes);
        }
        // Wait for the answer until the next tick is due.
        let mut answered = false;
        while !answered {
            let left = next.saturating_duration_since(Instant::now());
            if left.is_zero() || !wait_readable(sock.as_raw_fd(), left).unwrap_or(false) {
                break;
            }
            if let Ok(n) = sock.recv(&mut buf) {
                record(&mut rtt, sent.elapsed());
                answered = true;
                emu.on_frame(&buf[..n], &mut ev);
            }
        }
        if !answered {
            unanswered += 1;
        }
    }
    (rtt, unanswered)
}

fn pair() -> (UdpSocket, UdpSocket) {
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    a.connect(b.local_addr().unwrap()).unwrap();
    b.connect(a.local_addr().unwrap()).unwrap();
    a.set_nonblocking(true).unwrap();
    b.set_nonblocking(true).unwrap();
    (a, b)
}

/// Runs `f` with a thread beside it that wakes every 5 ms, as the gateway's drain does (an
/// idle machine sleeps deeper and wakes later: the anchor gets the same background).
fn with_background<T>(f: impl FnOnce() -> T) -> T {
    let idle = Arc::new(AtomicBool::new(false));
    let background = {
        let idle = idle.clone();
        std::thread::spawn(move || {
            while !idle.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    let out = f();
    idle.store(true, Ordering::Release);
    background.join().unwrap();
    out
}

/// The anchor: a responder that does nothing but answer. Returns (round trips, unanswered,
/// its receive-to-send times).
fn anchor(ticks: u64) -> (Vec<u64>, u64, Vec<u64>) {
    let (node_sock, echo_sock) = pair();
    let stop = Arc::new(AtomicBool::new(false));
    let echo = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut h = hist();
            let mut buf = [0u8; 64];
            while !stop.load(Ordering::Acquire) {
                if !wait_readable(echo_sock.as_raw_fd(), Duration::from_millis(10)).unwrap_or(false) {
                    continue;
                }
                let Ok(n) = echo_sock.recv(&mut buf) else { continue };
                let rx = Instant::now();
                let tick = if n >= 8 { u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]) } else { 0 };
                let c = Command { flags: 0, answers_tick: tick, voltage_mv: 0 };
                let _ = echo_sock.send(&c.encode());
                record(&mut h, rx.elapsed());
            }
            h
        })
    };

    let (rtt, lost) = node(&node_sock, ticks);
    stop.store(true, Ordering::Release);
    (rtt, lost, echo.join().unwrap())
}

fn main() {
    let ticks: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(5000);
    println!("link latency, {ticks} ticks at 500 Hz per side, loopback UDP, no SCHED_FIFO");

    let (raw_rtt, raw_lost, raw_resp) = with_background(|| anchor(ticks));

    // The gateway's loop on the hardware backend, running the paper's experiment.
    let (node_sock, gw_sock) = pair();
    let gw_addr = gw_sock.local_addr().unwrap();
    drop(gw_sock);
    let node_addr = node_sock.local_addr().unwrap();
    let link = UdpLink::connect(gw_addr, node_addr).unwrap();
    let stats = Arc::new(HwStats::default());
    let backend = HwBackend::new(Box::new(link), Calibration::default(), Limits::default(), stats.clone());
    let (lp, mut ports) = RtLoop::new(Box::new(backend), Payload::default(), LoopConfig::default(), MonotonicClock);
    let th = RtThread::spawn(lp, ThreadConfig { fifo_priority: None, lock_memory: false, cpu: None }).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let pump = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let spec = ExperimentSpec { duration_s: 600.0, ..ExperimentSpec::default() };
            let mut started = false;
            while !stop.load(Ordering::Acquire) {
                ports.beat(rt_core::rt::clock::monotonic_ns());
                if !started && ports.snapshot.read().tick > 50 {
                    let _ = ports.send(RtCommand::Start(Experiment::with_backend(1, &spec, None).unwrap()));
                    started = true;
                }
                while ports.samples.pop().is_ok() {}
                while ports.events.pop().is_ok() {}
                ports.collect_garbage();
                std::thread::sleep(Duration::from_millis(5));
            }
            ports
        })
    };
    let (gw_rtt, gw_lost) = node(&node_sock, ticks);
    stop.store(true, Ordering::Release);
    let _ports = pump.join().unwrap();
    drop(th.stop());
    let gw_resp = stats.latency_counts();
    // The anchor again, after: the machine's mood changes over a minute.
    let (raw2_rtt, raw2_lost, raw2_resp) = with_background(|| anchor(ticks));

    println!();
    let (_, raw_resp99) = line("raw UDP echo: frame received -> answer sent", &raw_resp);
    line("  (again, after the gateway)", &raw2_resp);
    let (_, gw_resp99) = line("gateway loop: frame received -> command sent", &gw_resp);
    let (_, raw_a) = line("raw UDP ping-pong: round trip at the node", &raw_rtt);
    let (_, raw_b) = line("  (again, after the gateway)", &raw2_rtt);
    let (_, gw99) = line("gateway: round trip at the node", &gw_rtt);
    let raw99 = raw_a.min(raw_b);
    println!("unanswered periods: raw {raw_lost} + {raw2_lost}, gateway {gw_lost}");
    println!(
        "p99 round trip, gateway / raw ping-pong (the better of the two): {:.2} (goal <= 1.5); responder p99 {gw_resp99} us vs {raw_resp99} us",
        f64::from(gw99) / f64::from(raw99.max(1))
    );
}
