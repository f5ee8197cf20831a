//! The loop against `cyclictest`, side by side, under load; and unpaced throughput.
//!
//!     cargo bench -p rt-core --bench loop_latency -- [--seconds 30] [--hogs 2]
//!
//! Runs, at the same time and for the same number of 2 ms periods at SCHED_FIFO 50:
//! `cyclictest -t1 -p50 -i2000 -m -q -h20000` (Debian package rt-tests) and the real-time
//! loop running the paper's IRC experiment back to back on the paced simulated arm (with a
//! drain thread taking its samples), while `--hogs` threads load the CPUs. Prints both
//! wake-up latency distributions, the loop's compute time per tick and its overruns, then
//! the unpaced throughput of one 60 s experiment through the loop thread.
#![allow(clippy::print_stdout)]

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rt::clock::monotonic_ns;
use rt_core::rt::thread::{RtThread, ThreadConfig};
use rt_core::rt::timing::Summary;
use rt_core::rt::*;
use rt_core::sim::SimArm;

fn arg(name: &str, default: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn pct(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Parses cyclictest's -h histogram (1 us buckets) into a sorted list of latencies in ns.
fn parse_cyclictest(out: &str) -> (Vec<u64>, u64) {
    let mut v = Vec::new();
    let mut overflows = 0;
    for line in out.lines() {
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest.trim().parse().unwrap_or(0);
            continue;
        }
        let mut it = line.split_whitespace();
        if let (Some(a), Some(b), None) = (it.next(), it.next(), it.next()) {
            if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                v.extend(std::iter::repeat_n(us * 1000, n as usize));
            }
        }
    }
    (v, overflows)
}

fn hog(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut buf = vec![0u64; 4 << 20]; // 32 MB of memory traffic
        let mut x = 1u64;
        while !stop.load(Ordering::Relaxed) {
            for i in (0..buf.len()).step_by(8) {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(buf[i]);
                buf[i] = x;
            }
        }
        x
    })
}

fn sim_backend(pacing: Pacing) -> Box<dyn Backend> {
    let spec = ExperimentSpec::default();
    Box::new(SimBackend::new(SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, 0, 4), pacing))
}

/// Drains a loop's ports until `stop`; re-submits the experiment whenever one ends.
fn drain(
    mut ports: RtPorts,
    spec: ExperimentSpec,
    pacing: Pacing,
    stop: Arc<AtomicBool>,
    resubmit: bool,
) -> (u64, u64, RtSched) {
    let (mut samples, mut ended) = (0u64, 0u64);
    // Only the recorded samples count for throughput; idle ones are live-only.
    let mut id = 1;
    ports.send(RtCommand::Start(Experiment::simulated(id, &spec, pacing).unwrap())).unwrap();
    while !stop.load(Ordering::Relaxed) {
        ports.beat(monotonic_ns());
        while let Ok(s) = ports.samples.pop() {
            samples += u64::from(s.phase.recorded());
        }
        while let Ok(e) = ports.events.pop() {
            if let RtEvent::Ended { .. } = e {
                ended += 1;
                if resubmit {
                    id += 1;
                    let _ = ports.send(RtCommand::Start(Experiment::simulated(id, &spec, pacing).unwrap()));
                } else {
                    stop.store(true, Ordering::Relaxed);
                }
            }
        }
        ports.collect_garbage();
        std::thread::sleep(Duration::from_millis(2));
    }
    (samples, ended, ports.snapshot.read().rt)
}

fn main() {
    let seconds = arg("--seconds", 30);
    let hogs = arg("--hogs", 2);
    // --pin 1: cyclictest on CPU 0 and the loop on CPU 1, so the two measured threads do not
    // queue behind each other; 0: both float.
    let pin = arg("--pin", 1) == 1;
    let periods = seconds * 500;
    println!(
        "# loop vs cyclictest: {seconds} s ({periods} periods of 2 ms), SCHED_FIFO 50, {hogs} CPU hog threads, {}",
        if pin { "cyclictest on CPU 0, loop on CPU 1" } else { "unpinned" }
    );

    let stop_hogs = Arc::new(AtomicBool::new(false));
    let hog_threads: Vec<_> = (0..hogs).map(|_| hog(stop_hogs.clone())).collect();

    let mut cargs = vec!["-t1", "-p50", "-i2000", "-m", "-q", "-h20000"];
    if pin {
        cargs.push("-a0");
    }
    let cyclic = Command::new("cyclictest")
        .args(cargs)
        .args(["-l", &periods.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn();

    let cfg = LoopConfig { latency_log: periods as usize + 1000, ..LoopConfig::default() };
    let (lp, ports) = RtLoop::new(sim_backend(Pacing::Paced), Payload::default(), cfg, MonotonicClock);
    let tcfg = ThreadConfig { cpu: pin.then_some(1), ..ThreadConfig::default() };
    let th = RtThread::spawn(lp, tcfg).expect("spawn the loop thread");
    let stop_drain = Arc::new(AtomicBool::new(false));
    let sd = stop_drain.clone();
    let drain_thread = std::thread::spawn(move || drain(ports, ExperimentSpec::default(), Pacing::Paced, sd, true));
    std::thread::sleep(Duration::from_secs(seconds) + Duration::from_millis(100));
    stop_drain.store(true, Ordering::Relaxed);
    let (samples, experiments, rt) = drain_thread.join().unwrap();
    let lp = th.stop();
    stop_hogs.store(true, Ordering::Relaxed);
    for h in hog_threads {
        h.join().unwrap();
    }

    let mut ours: Vec<u64> = lp.latency_log().iter().map(|&v| u64::from(v)).collect();
    // The first tick has no deadline to be late for.
    ours.remove(0);
    ours.truncate(periods as usize);
    ours.sort_unstable();
    let t = *lp.timing();
    println!("loop scheduling: {rt:?}");
    println!("loop: {} ticks, {samples} samples drained, {experiments} experiments completed", t.ticks);

    let row = |name: &str, v: &[u64]| {
        println!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} % |",
            v.len(),
            pct(v, 0.0) as f64 / 1e3,
            pct(v, 0.5) as f64 / 1e3,
            pct(v, 0.99) as f64 / 1e3,
            pct(v, 0.999) as f64 / 1e3,
            v.last().copied().unwrap_or(0) as f64 / 1e3,
            100.0 * v.iter().filter(|&&x| x > 2_000_000).count() as f64 / v.len().max(1) as f64,
        )
    };
    println!();
    println!("| wake-up latency | n | min us | p50 us | p99 us | p99.9 us | max us | > 2 ms |");
    println!("|---|---|---|---|---|---|---|---|");
    row("rt loop", &ours);
    let cyc = match cyclic {
        Ok(child) => {
            let out = child.wait_with_output().expect("cyclictest output");
            let (v, overflows) = parse_cyclictest(&String::from_utf8_lossy(&out.stdout));
            row("cyclictest", &v);
            if overflows > 0 {
                println!("(cyclictest: {overflows} samples beyond its 20 ms histogram, not in the figures)");
            }
            Some(v)
        }
        Err(e) => {
            println!("| cyclictest | not run: {e} (apt-get install rt-tests) | | | | | | |");
            None
        }
    };
    if let Some(c) = cyc.filter(|c| !c.is_empty()) {
        println!();
        println!(
            "ratio loop/cyclictest: p99 {:.2}x, p99.9 {:.2}x (target <= 1.2x)",
            pct(&ours, 0.99) as f64 / pct(&c, 0.99).max(1) as f64,
            pct(&ours, 0.999) as f64 / pct(&c, 0.999).max(1) as f64
        );
    }
    let c = Summary::from(&t.compute);
    println!();
    println!(
        "compute per tick: p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us (target p99 <= 20 us)",
        c.p50 as f64 / 1e3,
        c.p99 as f64 / 1e3,
        c.p999 as f64 / 1e3,
        c.max as f64 / 1e3
    );
    let pe = Summary::from(&t.period_error);
    println!(
        "period error: p50 {:.1} us, p99 {:.1} us, max {:.1} us; overruns {} ({:.2} %), longest streak {}, skipped deadlines {}",
        pe.p50 as f64 / 1e3,
        pe.p99 as f64 / 1e3,
        pe.max as f64 / 1e3,
        t.overruns,
        100.0 * t.overruns as f64 / t.ticks.max(1) as f64,
        t.longest_streak,
        t.skipped_deadlines
    );

    // Unpaced throughput: one 60 s experiment through the loop thread.
    let spec = ExperimentSpec { duration_s: 60.0, ..ExperimentSpec::default() };
    let (lp, ports) =
        RtLoop::new(sim_backend(Pacing::Unpaced), Payload::default(), LoopConfig::default(), MonotonicClock);
    let th = RtThread::spawn(lp, ThreadConfig { fifo_priority: None, lock_memory: false, cpu: None }).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let t0 = Instant::now();
    let (n, _, _) = drain(ports, spec, Pacing::Unpaced, stop, false);
    let dt = t0.elapsed().as_secs_f64();
    drop(th);
    println!();
    println!(
        "unpaced: one 60 s IRC experiment through the loop thread in {:.1} ms: {:.0} ticks/s ({:.0}x real time), {n} recorded samples drained",
        dt * 1e3,
        30_000.0 / dt,
        60.0 / dt
    );
}
