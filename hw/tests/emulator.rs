//! The hardware path end to end without the server: rt-core's loop with [`HwBackend`]
//! against the real `rig-emulator` binary, over UDP and a pseudo-terminal.
//!
//! Most runs use `--lockstep` (each tick starts when the command for the previous one has
//! arrived, at most one period later), so the physics does not depend on how this shared,
//! noisy host schedules two processes; one run is in real time with the watchdog and the
//! silence limit widened (this host is not real-time: see `rig-gateway check-rt`).

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hw::emulator::process::EmulatorProcess;
use hw::link::{serial::SerialLink, udp::UdpLink, Link};
use hw::{Calibration, HwBackend, HwStats};
use rig_proto::link::Limits;
use rt_core::experiment::ExperimentSpec;
use rt_core::metrics::{self, Metrics};
use rt_core::params::Payload;
use rt_core::rt::thread::{RtThread, ThreadConfig};
use rt_core::rt::{Experiment, LoopConfig, MonotonicClock, Outcome, RtCommand, RtEvent, RtLoop, RtPorts};
use rt_core::sample::Sample;
use serde_json::Value;

/// A running `rig-emulator` and its JSON lines (panicking on a missed deadline, for tests).
struct Emu(EmulatorProcess);

impl Emu {
    fn spawn(args: &[&str]) -> Self {
        Self(EmulatorProcess::spawn(Path::new(env!("CARGO_BIN_EXE_rig-emulator")), args).expect("rig-emulator starts"))
    }

    /// The next line with `"event": name`, within 20 s.
    fn wait_for(&mut self, name: &str) -> Value {
        let v = self.0.wait_for(name, Duration::from_secs(20));
        v.unwrap_or_else(|| panic!("no {name:?} line; saw {:?}", self.0.seen))
    }
}

impl std::ops::Deref for Emu {
    type Target = EmulatorProcess;
    fn deref(&self) -> &EmulatorProcess {
        &self.0
    }
}

impl std::ops::DerefMut for Emu {
    fn deref_mut(&mut self) -> &mut EmulatorProcess {
        &mut self.0
    }
}

fn udp_emulator(extra: &[&str]) -> (Emu, Box<dyn Link>) {
    let mut args = vec!["--udp", "127.0.0.1:0"];
    args.extend_from_slice(extra);
    let mut emu = Emu::spawn(&args);
    let l = emu.wait_for("listening");
    let addr = l["udp"].as_str().unwrap().parse().unwrap();
    (emu, Box::new(UdpLink::to(addr).unwrap()))
}

fn pty_emulator(extra: &[&str]) -> (Emu, Box<dyn Link>, tempdir::Dir) {
    let dir = tempdir::Dir::new();
    let path = dir.0.join("arm1");
    let p = path.to_str().unwrap().to_string();
    let mut args = vec!["--pty", p.as_str()];
    args.extend_from_slice(extra);
    let mut emu = Emu::spawn(&args);
    emu.wait_for("listening");
    let link = SerialLink::open(&path).unwrap();
    (emu, Box::new(link), dir)
}

mod tempdir {
    /// A fresh directory under target/tmp, removed on drop.
    pub struct Dir(pub std::path::PathBuf);
    impl Dir {
        pub fn new() -> Self {
            use std::sync::atomic::{AtomicU32, Ordering};
            static N: AtomicU32 = AtomicU32::new(0);
            let p = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
                "hw-{}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// One exchange at a time: each test runs two busy processes (the loop thread and the
/// emulator), and this host has two cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Lockstep runs: the silence limit wider than the protocol's 10 ms, so that a wake-up this
/// shared host delays is not a fault (the silence test still trips on a real silence).
fn lockstep_limits() -> Limits {
    Limits { silence_us: 50_000, ..Limits::default() }
}

/// A loop on the hardware backend.
struct Rig {
    ports: RtPorts,
    thread: Option<RtThread<MonotonicClock>>,
    stats: Arc<HwStats>,
    next_id: u64,
}

struct Run {
    samples: Vec<Sample>,
    outcome: Outcome,
    trips: Vec<&'static str>,
}

impl Rig {
    fn start(link: Box<dyn Link>, limits: Limits) -> Self {
        let stats = Arc::new(HwStats::default());
        let backend = HwBackend::new(link, Calibration::default(), limits, stats.clone());
        let (lp, ports) = RtLoop::new(Box::new(backend), Payload::default(), LoopConfig::default(), MonotonicClock);
        let thread = RtThread::spawn(lp, ThreadConfig { fifo_priority: None, lock_memory: false, cpu: None }).unwrap();
        Self { ports, thread: Some(thread), stats, next_id: 1 }
    }

    /// Waits until the node answers (the loop has taken frames for a while).
    fn wait_online(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut events = Vec::new();
        while self.stats.snapshot().link.fresh < 20 {
            assert!(Instant::now() < deadline, "the node never answered: {:?}", self.stats.snapshot());
            self.pump(&mut Vec::new(), &mut events);
        }
        let trips: Vec<_> = events.iter().filter(|e| matches!(e, RtEvent::Trip(_))).collect();
        assert!(trips.is_empty(), "tripped while idle: {trips:?}; {:?}", self.stats.snapshot());
    }

    fn pump(&mut self, samples: &mut Vec<Sample>, events: &mut Vec<RtEvent>) {
        self.ports.beat(rt_core::rt::clock::monotonic_ns());
        while let Ok(s) = self.ports.samples.pop() {
            if s.phase.recorded() {
                samples.push(s.sample);
            }
        }
        while let Ok(e) = self.ports.events.pop() {
            events.push(e);
        }
        self.ports.collect_garbage();
        std::thread::sleep(Duration::from_millis(2));
    }

    /// Runs `spec` once the loop accepts it: "not at rest" refusals are retried (the link
    /// of an arm stopped mid-motion vibrates on for a while).
    fn run_when_at_rest(&mut self, spec: &ExperimentSpec) -> Run {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            match self.try_run(spec) {
                Ok(r) => return r,
                Err(reason) => {
                    assert!(reason.contains("not at rest"), "{reason}");
                    assert!(Instant::now() < deadline, "never at rest");
                    self.pump(&mut Vec::new(), &mut Vec::new());
                }
            }
        }
    }

    /// Runs `spec` on the rig and waits for its end (or a trip), within 60 s.
    fn run(&mut self, spec: &ExperimentSpec) -> Run {
        self.try_run(spec).unwrap_or_else(|r| panic!("rejected: {r}"))
    }

    fn try_run(&mut self, spec: &ExperimentSpec) -> Result<Run, &'static str> {
        let id = self.next_id;
        self.next_id += 1;
        self.ports.send(RtCommand::Start(Experiment::with_backend(id, spec, None).unwrap())).unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        let (mut samples, mut events) = (Vec::new(), Vec::new());
        let outcome = loop {
            assert!(Instant::now() < deadline, "no end within 60 s; events {events:?}");
            self.pump(&mut samples, &mut events);
            if let Some(o) = events.iter().find_map(|e| match e {
                RtEvent::Ended { id: i, outcome, .. } if *i == id => Some(Ok(*outcome)),
                RtEvent::Rejected { id: i, reason, .. } if *i == id => Some(Err(*reason)),
                _ => None,
            }) {
                break o?;
            }
        };
        // The samples of the last tick come before its Ended event; take what is left.
        self.pump(&mut samples, &mut events);
        let trips =
            events.iter().filter_map(|e| if let RtEvent::Trip(t) = e { Some(t.detail) } else { None }).collect();
        Ok(Run { samples, outcome, trips })
    }

    /// Clears the latched fault, once the safe stop is over (a clear during it is refused).
    fn clear(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            assert!(Instant::now() < deadline, "the fault never cleared");
            self.ports.send(RtCommand::ClearFault).unwrap();
            let mut events = Vec::new();
            loop {
                self.pump(&mut Vec::new(), &mut events);
                if events.iter().any(|e| matches!(e, RtEvent::FaultCleared { .. })) {
                    return;
                }
                if events.iter().any(|e| matches!(e, RtEvent::Rejected { .. })) {
                    break;
                }
                assert!(Instant::now() < deadline, "no answer to the clear");
            }
        }
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            drop(t.stop());
        }
    }
}

fn paper_spec(seconds: f64) -> ExperimentSpec {
    ExperimentSpec { duration_s: seconds, seed: 5, ..ExperimentSpec::default() }
}

/// Metrics as a real rig computes them: from the observer's tip estimate.
fn metrics_of(samples: &[Sample], spec: &ExperimentSpec) -> Metrics {
    let est: Vec<Sample> = samples.iter().map(|s| Sample { theta_t: f64::NAN, ..*s }).collect();
    metrics::compute(&est, spec.trajectory.target())
}

/// The hardware run against the pure simulation of the same request: the stated tolerance
/// (ARCHITECTURE.md, "The hardware path"). What differs: the emulated arm's noise has run on
/// while the rig idled, commands travel in whole millivolts, and a real rig's trajectory
/// starts from wherever the joint is.
fn assert_close(hw: &[Sample], spec: &ExperimentSpec) {
    let sim = rt_core::runner::run_experiment(spec).unwrap().samples;
    assert_eq!(hw.len(), sim.len(), "one sample per tick");
    let rms = |f: &dyn Fn(&Sample) -> f64| {
        (hw.iter().zip(&sim).map(|(a, b)| (f(a) - f(b)).powi(2)).sum::<f64>() / hw.len() as f64).sqrt()
    };
    let d_theta = rms(&|s| s.theta_m);
    let d_gamma = rms(&|s| s.gamma_c);
    assert!(d_theta < 2e-3, "theta_m differs by {d_theta} rad RMS");
    assert!(d_gamma < 0.02, "gamma_c differs by {d_gamma} N m RMS");
    let (a, b) = (metrics_of(hw, spec), metrics_of(&sim, spec));
    assert!((a.overshoot_pct - b.overshoot_pct).abs() < 1.0, "overshoot {a:?} vs {b:?}");
    // The steady-state error is itself about 2.4e-3 rad (1.5 encoder counts) and differed by
    // 5e-6 to 5e-5 rad when measured (2026-12-21): a tenth of its own size bounds it.
    let sse_tol = 0.1 * b.steady_state_error_m_rad.abs().max(1e-4);
    assert!((a.steady_state_error_m_rad - b.steady_state_error_m_rad).abs() < sse_tol, "{a:?} vs {b:?}");
    // Not the peak voltage: one ADC step of noise on Gamma_c in the first tick is a 0.8 V
    // kick from the IRC, and the emulated arm's noise has run on while the rig idled.
    assert!((a.peak_gamma_c_nm - b.peak_gamma_c_nm).abs() < 0.05 * b.peak_gamma_c_nm, "{a:?} vs {b:?}");
    match (a.settling_time_s, b.settling_time_s) {
        (Some(x), Some(y)) => assert!((x - y).abs() < 0.05, "settling {x} vs {y}"),
        other => panic!("settling {other:?}"),
    }
}

#[test]
fn the_paper_experiment_over_udp_matches_the_simulation() {
    let _one = serial();
    let (_emu, link) = udp_emulator(&["--lockstep", "--seed", "5"]);
    let mut rig = Rig::start(link, lockstep_limits());
    rig.wait_online();
    let spec = paper_spec(5.0);
    let run = rig.run(&spec);
    assert_eq!(run.outcome, Outcome::Succeeded, "trips {:?}", run.trips);
    assert_close(&run.samples, &spec);
    let s = rig.stats.snapshot();
    assert_eq!((s.link.lost, s.link.corrupted, s.link.faults), (0, 0, 0), "{s:?}");
    assert!(s.latency_p99_us.is_some());
}

#[test]
fn the_paper_experiment_over_a_pty_matches_the_simulation() {
    let _one = serial();
    let (_emu, link, _dir) = pty_emulator(&["--lockstep", "--seed", "5"]);
    let mut rig = Rig::start(link, lockstep_limits());
    rig.wait_online();
    let spec = paper_spec(5.0);
    let run = rig.run(&spec);
    assert_eq!(run.outcome, Outcome::Succeeded, "trips {:?}", run.trips);
    assert_close(&run.samples, &spec);
}

#[test]
fn in_real_time_the_paper_experiment_still_matches() {
    let _one = serial();
    // Real time on a host that is not real-time: widen the node's watchdog and the silence
    // limit so a late wake-up of either process is not a fault.
    let (_emu, link) = udp_emulator(&["--seed", "5", "--watchdog-periods", "50"]);
    let mut rig = Rig::start(link, Limits { silence_us: 100_000, ..Limits::default() });
    rig.wait_online();
    let spec = paper_spec(3.0);
    let run = rig.run(&spec);
    assert_eq!(run.outcome, Outcome::Succeeded, "trips {:?}", run.trips);
    // A command that reaches the node after its next tick leaves the old voltage on for a
    // period: looser than in lockstep.
    let sim = rt_core::runner::run_experiment(&spec).unwrap().samples;
    let d = (run.samples.iter().zip(&sim).map(|(a, b)| (a.theta_m - b.theta_m).powi(2)).sum::<f64>()
        / sim.len() as f64)
        .sqrt();
    assert!(d < 5e-3, "theta_m differs by {d} rad RMS");
}

#[test]
fn isolated_losses_duplicates_reordering_and_damage_are_tolerated_and_counted() {
    let _one = serial();
    let (mut emu, link) = udp_emulator(&[
        "--lockstep",
        "--seed",
        "5",
        "--faults",
        "loss=0.004,dup=0.01,reorder=0.01,corrupt=0.003,delay_ms=0.2,jitter_ms=0.3",
    ]);
    let mut rig = Rig::start(link, lockstep_limits());
    rig.wait_online();
    let spec = paper_spec(5.0);
    let run = rig.run(&spec);
    assert_eq!(run.outcome, Outcome::Succeeded, "trips {:?}", run.trips);
    let s = rig.stats.snapshot().link;
    assert!(s.lost > 0 && s.duplicated > 0 && s.reordered > 0 && s.corrupted > 0, "{s:?}");
    assert_eq!(s.faults, 0, "{s:?}");
    // A lost frame is a tick the loop never saw: the record is a little shorter in node
    // time but complete in samples, and close to the simulation.
    assert_eq!(run.samples.len() as u64, spec.ticks());
    let m = metrics_of(&run.samples, &spec);
    let b = metrics_of(&rt_core::runner::run_experiment(&spec).unwrap().samples, &spec);
    assert!((m.overshoot_pct - b.overshoot_pct).abs() < 2.0, "{m:?} vs {b:?}");
    assert!(emu.drain().iter().all(|v| v["event"] != "watchdog"), "{:?}", emu.seen);
}

/// Starts a run on an emulator with `faults` and returns the trip's cause and the run.
fn trip_with(faults: &str) -> (&'static str, Run, Rig, Emu) {
    let (emu, link) = udp_emulator(&["--lockstep", "--seed", "5", "--faults", faults]);
    let mut rig = Rig::start(link, lockstep_limits());
    rig.wait_online();
    let run = rig.run(&paper_spec(3.0));
    assert!(matches!(run.outcome, Outcome::Failed(_)), "{faults}: {:?}", run.outcome);
    assert_eq!(run.trips.len(), 1, "{faults}: {:?}", run.trips);
    (run.trips[0], run, rig, emu)
}

#[test]
fn silence_ends_in_a_safe_stop_and_the_rig_comes_back_after_a_clear() {
    let _one = serial();
    let (cause, run, mut rig, mut emu) = trip_with("silence_at_s=1,silence_for_s=0.2");
    assert_eq!(cause, "I/O node silent: no valid frame for 10 ms", "(the message names the protocol's limit)");
    // 1 s of node time after the first command, some of it spent before the start.
    assert!(!run.samples.is_empty() && run.samples.len() < 500, "{}", run.samples.len());
    // The node latched on its own meanwhile (no command while it was silent).
    let w = emu.wait_for("watchdog");
    assert_eq!(w["periods"], 5);
    assert_eq!(w["motor"], "disabled");
    emu.wait_for("silence_end");
    rig.clear();
    emu.wait_for("cleared");
    let again = rig.run_when_at_rest(&paper_spec(0.5));
    assert_eq!(again.outcome, Outcome::Succeeded, "{:?}", again.trips);
}

#[test]
fn a_node_reboot_ends_in_a_safe_stop_and_is_accepted_after_a_clear() {
    let _one = serial();
    let (cause, _run, mut rig, mut emu) = trip_with("reboot_at_s=1");
    assert_eq!(cause, "I/O node rebooted");
    emu.wait_for("fault");
    rig.clear();
    // Cut off mid-motion, the link vibrates on: a start is refused until it is at rest.
    let again = rig.run_when_at_rest(&paper_spec(0.5));
    assert_eq!(again.outcome, Outcome::Succeeded, "{:?}", again.trips);
}

#[test]
fn a_stuck_sensor_a_glitch_and_a_corruption_burst_end_in_a_safe_stop() {
    let _one = serial();
    let (cause, ..) = trip_with("stuck_sensor_at_s=1");
    assert_eq!(cause, "strain sensor stuck: its ADC sequence stopped advancing");
    let (cause, ..) = trip_with("glitch_at_s=1");
    assert_eq!(cause, "encoder glitch: an implausible step in one tick");
}

#[test]
fn a_corruption_burst_is_counted_while_idle_and_trips_a_run() {
    let _one = serial();
    let (cause, _run, rig, _emu) = trip_with("corrupt=0.7");
    assert_eq!(cause, "I/O link corrupted: repeated CRC errors");
    let s = rig.stats.snapshot().link;
    assert!(s.corrupted >= 3 && s.faults >= 1, "{s:?}");
}

#[test]
fn without_a_node_the_rig_is_offline_not_faulted_and_comes_online_with_it() {
    let _one = serial();
    // A port nobody serves (yet).
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap();
    drop(sock);
    let mut rig = Rig::start(Box::new(UdpLink::to(addr).unwrap()), lockstep_limits());
    let deadline = Instant::now() + Duration::from_secs(20);
    while !rig.ports.snapshot.read().offline {
        assert!(Instant::now() < deadline, "never offline");
        rig.pump(&mut Vec::new(), &mut Vec::new());
    }
    rig.ports.send(RtCommand::Start(Experiment::with_backend(99, &paper_spec(0.5), None).unwrap())).unwrap();
    let mut events = Vec::new();
    let reason = loop {
        assert!(Instant::now() < deadline, "never refused: {events:?}");
        rig.pump(&mut Vec::new(), &mut events);
        if let Some(r) = events.iter().find_map(|e| match e {
            RtEvent::Rejected { reason, .. } => Some(*reason),
            _ => None,
        }) {
            break r;
        }
    };
    assert_eq!(reason, "the rig's I/O node is offline");
    assert!(!events.iter().any(|e| matches!(e, RtEvent::Trip(_))), "{events:?}");
    assert!(!rig.stats.snapshot().online);
    let _emu = Emu::spawn(&["--udp", &addr.to_string(), "--lockstep"]);
    rig.wait_online();
    let run = rig.run(&paper_spec(0.5));
    assert_eq!(run.outcome, Outcome::Succeeded, "{:?}", run.trips);
}

#[test]
fn a_gateway_that_starts_clears_the_latch_its_predecessor_left_without_a_fault() {
    let _one = serial();
    let (mut emu, link) = udp_emulator(&["--lockstep", "--seed", "5"]);
    let addr: std::net::SocketAddr = emu.seen[0]["udp"].as_str().unwrap().parse().unwrap();
    let mut first = Rig::start(link, lockstep_limits());
    first.wait_online();
    drop(first); // the loop stops: no more commands
    let w = emu.wait_for("watchdog");
    assert_eq!(w["periods"], 5, "{w}");
    let mut second = Rig::start(Box::new(UdpLink::to(addr).unwrap()), lockstep_limits());
    second.wait_online(); // and no trip while idle
    emu.wait_for("cleared");
    let run = second.run(&paper_spec(0.5));
    assert_eq!(run.outcome, Outcome::Succeeded, "{:?}", run.trips);
}
