//! The 500 Hz loop: pacing, hand-off, safety (issue: "the 500 Hz real-time loop, backends,
//! and safety"). Most tests step the loop by hand with a ManualClock; faults are injected.

use rt_core::controller::ControllerKind;
use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rt::thread::{RtThread, ThreadConfig};
use rt_core::rt::*;
use rt_core::runner::run_experiment;
use rt_core::sample::{flags, Sample};
use rt_core::sim::SimArm;

struct Harness {
    lp: RtLoop<ManualClock>,
    ports: RtPorts,
    clock: ManualClock,
    recorded: Vec<Sample>,
    live: Vec<LoopSample>,
    events: Vec<RtEvent>,
    read: bool,
}

fn idle_backend(pacing: Pacing) -> Box<dyn Backend> {
    let spec = ExperimentSpec::default();
    let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, 0, 4);
    Box::new(SimBackend::new(arm, pacing))
}

impl Harness {
    fn new(cfg: LoopConfig, pacing: Pacing) -> Self {
        let clock = ManualClock::new(1_000_000_000);
        let (lp, ports) = RtLoop::new(idle_backend(pacing), Payload::default(), cfg, clock.clone());
        Self { lp, ports, clock, recorded: Vec::new(), live: Vec::new(), events: Vec::new(), read: true }
    }

    /// One tick woken `late_ns` after its deadline (paced) or right away (unpaced).
    fn tick_late(&mut self, late_ns: u64) {
        match self.lp.next_deadline() {
            Some(d) => self.clock.set(d + late_ns),
            None => self.clock.advance(TICK_NS),
        }
        self.ports.beat(self.clock.now_ns());
        let now = self.clock.now_ns();
        self.lp.step(now);
        self.drain_events();
        if self.read {
            self.drain_samples();
        }
    }

    fn tick(&mut self) {
        self.tick_late(0);
    }

    fn drain_samples(&mut self) {
        while let Ok(s) = self.ports.samples.pop() {
            if s.phase.recorded() {
                self.recorded.push(s.sample);
            } else {
                self.live.push(s);
            }
        }
    }

    fn drain_events(&mut self) {
        while let Ok(e) = self.ports.events.pop() {
            self.events.push(e);
        }
        self.ports.collect_garbage();
    }

    fn start(&mut self, id: u64, spec: &ExperimentSpec, pacing: Pacing) {
        self.ports.send(RtCommand::Start(Experiment::simulated(id, spec, pacing).unwrap())).unwrap();
    }

    fn ended(&self, id: u64) -> Option<(Outcome, u64)> {
        self.events.iter().find_map(|e| match e {
            RtEvent::Ended { id: i, outcome, samples, .. } if *i == id => Some((*outcome, *samples)),
            _ => None,
        })
    }

    fn trip(&self) -> Option<Trip> {
        self.events.iter().find_map(|e| if let RtEvent::Trip(t) = e { Some(*t) } else { None })
    }

    /// Ticks until experiment `id` has ended (bounded).
    fn run_until_ended(&mut self, id: u64, max_ticks: u64, late: impl Fn(u64) -> u64) -> (Outcome, u64) {
        for k in 0..max_ticks {
            self.tick_late(late(k));
            if let Some(r) = self.ended(id) {
                return r;
            }
        }
        panic!("experiment {id} did not end within {max_ticks} ticks; events {:?}", self.events);
    }
}

fn same_samples(a: &[Sample], b: &[Sample]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        let fx = [x.t, x.theta_t_ref, x.theta_m_ref, x.theta_m, x.theta_t, x.theta_t_est, x.gamma_c, x.voltage];
        let fy = [y.t, y.theta_t_ref, y.theta_m_ref, y.theta_m, y.theta_t, y.theta_t_est, y.gamma_c, y.voltage];
        assert_eq!(x.seq, y.seq);
        assert_eq!(fx.map(f64::to_bits), fy.map(f64::to_bits), "sample {}", x.seq);
        assert_eq!(x.flags & flags::SATURATED, y.flags & flags::SATURATED);
    }
}

#[test]
fn paced_and_unpaced_runs_give_the_headless_samples_bit_for_bit() {
    let spec = ExperimentSpec { seed: 9, ..ExperimentSpec::default() };
    let headless = run_experiment(&spec).unwrap().samples;

    // Paced, with a nasty wall clock: jitter and whole missed periods.
    let mut paced = Harness::new(LoopConfig::default(), Pacing::Paced);
    paced.tick();
    paced.start(1, &spec, Pacing::Paced);
    let jitter = |k: u64| match k % 97 {
        0 => 5_300_000, // overrun: two slots missed
        n => (n * 13_337) % 1_900_000,
    };
    let (outcome, n) = paced.run_until_ended(1, 3000, jitter);
    assert_eq!((outcome, n), (Outcome::Succeeded, 2500));
    assert!(paced.lp.timing().overruns > 20, "overruns were injected");
    assert!(paced.recorded.iter().any(|s| s.flags & flags::OVERRUN != 0), "overrun ticks are flagged");

    let mut unpaced = Harness::new(LoopConfig::default(), Pacing::Unpaced);
    unpaced.start(1, &spec, Pacing::Unpaced);
    assert_eq!(unpaced.run_until_ended(1, 3000, |_| 0), (Outcome::Succeeded, 2500));

    same_samples(&paced.recorded, &headless);
    same_samples(&unpaced.recorded, &headless);
}

#[test]
fn the_real_thread_paced_and_unpaced_match_the_headless_run() {
    let spec = ExperimentSpec { duration_s: 1.0, seed: 5, ..ExperimentSpec::default() };
    let headless = run_experiment(&spec).unwrap().samples;
    for pacing in [Pacing::Paced, Pacing::Unpaced] {
        let (lp, mut ports) =
            RtLoop::new(idle_backend(pacing), Payload::default(), LoopConfig::default(), MonotonicClock);
        let th = RtThread::spawn(lp, ThreadConfig { fifo_priority: None, lock_memory: false, cpu: None }).unwrap();
        ports.send(RtCommand::Start(Experiment::simulated(7, &spec, pacing).unwrap())).unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        let mut got = Vec::new();
        let mut ended = None;
        loop {
            // Recorded samples are pushed before the Ended event of the same tick.
            let done = ended.is_some();
            assert!(std::time::Instant::now() < deadline, "no end of experiment within 30 s");
            ports.beat(rt_core::rt::clock::monotonic_ns());
            while let Ok(s) = ports.samples.pop() {
                if s.phase.recorded() {
                    got.push(s.sample);
                }
            }
            while let Ok(e) = ports.events.pop() {
                if let RtEvent::Ended { outcome, samples, .. } = e {
                    ended = Some((outcome, samples));
                }
            }
            ports.collect_garbage();
            if done {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(ended, Some((Outcome::Succeeded, 500)), "{pacing:?}");
        same_samples(&got, &headless);
        let lp = th.stop();
        assert_eq!(lp.phase(), Phase::Idle);
    }
}

#[test]
fn a_stalled_consumer_does_not_stop_the_tick_and_the_record_stays_complete() {
    // Nobody reads during the experiment; the ring (16 s) holds the whole 5 s record.
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.read = false;
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    let (outcome, n) = h.run_until_ended(1, 3000, |_| 0);
    assert_eq!((outcome, n), (Outcome::Succeeded, 2500));
    // Idle ticks keep running while the consumer is still away, and never crowd the ring.
    for _ in 0..6000 {
        h.tick();
    }
    assert!(h.lp.timing().ticks > 8500);
    h.drain_samples();
    assert_eq!(h.recorded.len(), 2500);
    assert!(h.recorded.iter().enumerate().all(|(k, s)| s.seq == k as u64), "complete and in order");
    let snap = *h.ports.snapshot.read();
    assert!(snap.live_dropped > 0, "live-only samples were dropped (and counted) instead");
}

#[test]
fn a_record_that_cannot_be_complete_fails_loudly() {
    let cfg = LoopConfig { sample_ring: 1000, ..LoopConfig::default() };
    let mut h = Harness::new(cfg, Pacing::Paced);
    h.read = false;
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    let (outcome, n) = h.run_until_ended(1, 3000, |_| 0);
    match outcome {
        Outcome::Failed(reason) => assert!(reason.contains("telemetry ring full"), "{reason}"),
        o => panic!("expected a failure, got {o:?}"),
    }
    h.drain_samples();
    assert_eq!(h.recorded.len() as u64, n, "the event says exactly how many samples the record has");
    assert!((500..1000).contains(&n), "{n}");
    // The arm is brought to rest and the rig is usable again (no fault latched).
    for _ in 0..500 {
        h.tick();
    }
    assert_eq!(h.lp.phase(), Phase::Idle);
}

/// Runs `spec` with `cfg` until a trip; returns the harness.
fn trip_with(cfg: LoopConfig, spec: &ExperimentSpec, late: impl Fn(u64) -> u64) -> Harness {
    let mut h = Harness::new(cfg, Pacing::Paced);
    h.tick();
    h.start(1, spec, Pacing::Paced);
    let (outcome, _) = h.run_until_ended(1, 5000, late);
    assert!(matches!(outcome, Outcome::Failed(_)), "{outcome:?}");
    h
}

fn assert_safe_stop(h: &mut Harness, cause: TripCause) {
    let t = h.trip().expect("a trip event");
    assert_eq!(t.cause, cause);
    assert_eq!(t.experiment, 1);
    assert_eq!(h.ended(1).unwrap().0, Outcome::Failed(cause.as_str()));
    for _ in 0..500 {
        h.tick();
    }
    assert_eq!(h.lp.phase(), Phase::Faulted, "latched");
    let last = h.live.last().unwrap().sample;
    assert_eq!(last.voltage, 0.0, "at rest at 0 V");
    let snap = *h.ports.snapshot.read();
    assert_eq!(snap.fault.map(|f| f.cause), Some(cause));
    // Refuses new experiments until cleared.
    h.start(2, &ExperimentSpec::default(), Pacing::Paced);
    h.tick();
    assert!(h.events.iter().any(|e| matches!(e, RtEvent::Rejected { what: CommandKind::Start, id: 2, .. })));
    h.ports.send(RtCommand::ClearFault).unwrap();
    h.tick();
    assert_eq!(h.lp.phase(), Phase::Idle);
    h.start(3, &ExperimentSpec { duration_s: 0.1, ..ExperimentSpec::default() }, Pacing::Paced);
    assert_eq!(h.run_until_ended(3, 200, |_| 0).0, Outcome::Succeeded);
}

#[test]
fn joint_limit_trips_and_the_joint_is_held() {
    let limits = SafetyLimits { joint_limit_rad: 0.3, ..SafetyLimits::default() };
    let mut h = trip_with(LoopConfig { limits, ..LoopConfig::default() }, &ExperimentSpec::default(), |_| 0);
    let t = h.trip().unwrap();
    assert!(t.value > 0.3 && t.value < 0.31, "tripped at {}", t.value);
    // Held near where it tripped during the hold phase (not flung on to 0.5 rad).
    for _ in 0..100 {
        h.tick();
    }
    let held = h.live.last().unwrap().sample.theta_m;
    assert!((held - t.value).abs() < 0.02, "held at {held} after tripping at {}", t.value);
    assert_safe_stop(&mut h, TripCause::JointLimit);
}

#[test]
fn link_overload_trips() {
    let limits = SafetyLimits { gamma_limit_nm: 0.3, ..SafetyLimits::default() };
    let spec =
        ExperimentSpec { controller: ControllerKind::Pd, payload: Payload::new(0.3), ..ExperimentSpec::default() };
    let mut h = trip_with(LoopConfig { limits, ..LoopConfig::default() }, &spec, |_| 0);
    assert!(h.trip().unwrap().value.abs() > 0.3);
    assert_safe_stop(&mut h, TripCause::CouplingTorque);
}

#[test]
fn velocity_limit_trips() {
    let limits = SafetyLimits { velocity_limit_rad_s: 0.3, ..SafetyLimits::default() };
    let mut h = trip_with(LoopConfig { limits, ..LoopConfig::default() }, &ExperimentSpec::default(), |_| 0);
    assert_safe_stop(&mut h, TripCause::Velocity);
}

#[test]
fn a_streak_of_overruns_trips_but_isolated_ones_do_not() {
    // Isolated overruns (one in 50) are counted and flagged but do not stop the arm.
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    let (o, _) = h.run_until_ended(1, 4000, |k| if k % 50 == 7 { 4_100_000 } else { 0 });
    assert_eq!(o, Outcome::Succeeded);
    assert!(h.lp.timing().overruns >= 40 && h.lp.timing().longest_streak == 1);
    // A streak trips: from tick 600 on, every tick wakes 3 ms late.
    let mut h = trip_with(LoopConfig::default(), &ExperimentSpec::default(), |k| if k >= 600 { 3_000_000 } else { 0 });
    let t = h.trip().unwrap();
    assert_eq!(t.value, 25.0);
    // Skip-ahead: after a late wake the next deadline is in the future, no catch-up burst.
    let now = h.clock.now_ns();
    assert!(h.lp.next_deadline().unwrap() > now);
    assert_safe_stop(&mut h, TripCause::OverrunStreak);
}

#[test]
fn a_backend_fault_trips() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.tick();
    let spec = ExperimentSpec::default();
    let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, spec.seed, 4);
    let faulty = Box::new(SimBackend::new(arm, Pacing::Paced).fail_after(400));
    h.ports.send(RtCommand::Start(Experiment::with_backend(1, &spec, Some(faulty)).unwrap())).unwrap();
    let (o, n) = h.run_until_ended(1, 1000, |_| 0);
    assert_eq!(o, Outcome::Failed("simulated I/O failure"), "the record names the backend's own cause");
    assert_eq!(n, 400, "the record holds every tick before the fault");
    assert_eq!(h.trip().unwrap().detail, "simulated I/O failure");
    // The rig stays faulted while its I/O is broken; the stop completes regardless.
    for _ in 0..500 {
        h.tick();
    }
    assert_eq!(h.lp.phase(), Phase::Faulted);
}

#[test]
fn losing_the_heartbeat_trips() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.tick();
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    let hb = h.clock.now_ns();
    for _ in 0..2000 {
        let d = h.lp.next_deadline().unwrap();
        h.clock.set(d);
        h.ports.beat(hb); // the server froze at `hb`
        h.lp.step(d);
        h.drain_events();
        h.drain_samples();
        if h.ended(1).is_some() {
            break;
        }
    }
    let t = h.trip().expect("trip");
    assert_eq!(t.cause, TripCause::HeartbeatLost);
    assert!(t.value > 1.0 && t.value < 1.01, "after the 1 s timeout: {}", t.value);
    assert_safe_stop(&mut h, TripCause::HeartbeatLost);
}

#[test]
fn e_stop_is_immediate() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    for _ in 0..300 {
        h.tick();
    }
    assert!(h.recorded.last().unwrap().voltage != 0.0);
    h.ports.send(RtCommand::EStop).unwrap();
    h.tick();
    let s = h.live.last().unwrap().sample;
    assert_eq!(s.voltage, 0.0, "0 V in the very tick the e-stop is seen");
    assert!(s.flags & flags::SAFETY != 0);
    assert_safe_stop(&mut h, TripCause::EStop);
}

#[test]
fn abort_stops_safely_without_latching_and_payload_changes_only_when_idle() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    for _ in 0..200 {
        h.tick();
    }
    h.ports.send(RtCommand::SetPayload { payload: Payload::new(0.3), backend: None }).unwrap();
    h.ports.send(RtCommand::Abort { id: 1 }).unwrap();
    h.tick();
    assert!(h.events.iter().any(|e| matches!(e, RtEvent::Rejected { what: CommandKind::SetPayload, .. })));
    assert_eq!(h.ended(1).unwrap().0, Outcome::Aborted);
    for _ in 0..500 {
        h.tick();
    }
    assert_eq!(h.lp.phase(), Phase::Idle);
    assert!(h.trip().is_none());
    h.ports
        .send(RtCommand::SetPayload { payload: Payload::new(0.3), backend: Some(idle_backend(Pacing::Paced)) })
        .unwrap();
    h.tick();
    assert_eq!(h.ports.snapshot.read().payload, Payload::new(0.3));
    // Phases seen, in order.
    let phases: Vec<Phase> = h
        .events
        .iter()
        .filter_map(|e| if let RtEvent::Phase { phase, .. } = e { Some(*phase) } else { None })
        .collect();
    assert_eq!(phases, [Phase::Arming, Phase::Running, Phase::Stopping, Phase::Idle]);
}

#[test]
fn sequencing_and_timing_figures() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.start(1, &ExperimentSpec::default(), Pacing::Paced);
    let lateness = |k: u64| (k % 10) * 100_000; // 0..0.9 ms, uniform
    h.run_until_ended(1, 3000, lateness);
    let phases: Vec<Phase> = h
        .events
        .iter()
        .filter_map(|e| if let RtEvent::Phase { phase, .. } = e { Some(*phase) } else { None })
        .collect();
    assert_eq!(phases, [Phase::Arming, Phase::Running, Phase::Settling, Phase::Idle]);
    let settling_at = h.events.iter().find_map(|e| match e {
        RtEvent::Phase { phase: Phase::Settling, tick, .. } => Some(*tick),
        _ => None,
    });
    let started = h.events.iter().find_map(|e| if let RtEvent::Started { tick, .. } = e { Some(*tick) } else { None });
    assert_eq!(settling_at.unwrap() - started.unwrap(), 500 - 1, "settling from the end of the 1 s trajectory");
    let t = h.lp.timing();
    let lat = rt_core::rt::timing::Summary::from(&t.wake_latency);
    assert_eq!(lat.max, 900_000);
    // Lateness 0, 0.1, ..., 0.9 ms equally often: the median is 0.4 ms (bucketed, +12.5 % at most).
    assert!(lat.p50 >= 400_000 && lat.p50 <= 452_000, "p50 {}", lat.p50);
    assert_eq!(t.overruns, 0);
    // Progress in the snapshot during a run.
    h.start(2, &ExperimentSpec::default(), Pacing::Paced);
    for _ in 0..1255 {
        h.tick();
    }
    let snap = *h.ports.snapshot.read();
    assert_eq!(snap.experiment, 2);
    assert!((snap.progress() - 0.5).abs() < 0.01, "progress {}", snap.progress());
}

#[test]
fn after_an_experiment_the_rig_gets_its_own_backend_back() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    h.start(1, &ExperimentSpec { duration_s: 0.2, ..ExperimentSpec::default() }, Pacing::Unpaced);
    h.tick();
    h.tick();
    h.tick();
    h.tick();
    h.tick();
    h.tick();
    assert_eq!(h.lp.pacing(), Pacing::Unpaced, "the experiment runs on the arm it brought");
    assert_eq!(h.run_until_ended(1, 500, |_| 0).0, Outcome::Succeeded);
    h.tick();
    assert_eq!(h.lp.pacing(), Pacing::Paced, "and the rig's own (paced) arm is back once idle");
    assert_eq!(h.ports.snapshot.read().pacing, Some(Pacing::Paced));
}

/// A quiet consumer of an idle paced loop is rung every `QUIET_RING_TICKS` ticks, not every
/// tick; an event (a payload change) rings at once; a run rings every tick however quiet the
/// consumer is; and none of it changes a sample: the idle ones are all there, in batches.
#[test]
fn a_quiet_idle_loop_rings_in_batches_and_a_run_rings_every_tick() {
    let mut h = Harness::new(LoopConfig::default(), Pacing::Paced);
    let bell = h.ports.doorbell.clone();
    let rings = |h: &mut Harness, ticks: u64| {
        let before = bell.rings();
        for _ in 0..ticks {
            h.tick();
        }
        bell.rings() - before
    };
    assert_eq!(rings(&mut h, 100), 100, "someone watches: every tick rings");
    bell.set_quiet(true);
    let n = rings(&mut h, 10 * QUIET_RING_TICKS);
    assert!((9..=11).contains(&n), "quiet and idle: {n} rings in {} ticks", 10 * QUIET_RING_TICKS);
    let live_before = h.live.len();
    rings(&mut h, QUIET_RING_TICKS);
    assert_eq!(h.live.len() - live_before, QUIET_RING_TICKS as usize, "every idle sample is still pushed");

    // An event rings on its tick, quiet or not.
    rings(&mut h, QUIET_RING_TICKS); // line up just after a ring
    let payload = Payload { mass_kg: 0.1, ..Payload::default() };
    h.ports.send(RtCommand::SetPayload { payload, backend: None }).unwrap();
    assert_eq!(rings(&mut h, 1), 1, "a payload change rings at once");
    assert!(h.events.iter().any(|e| matches!(e, RtEvent::PayloadSet { .. })), "{:?}", h.events);

    // A run rings every tick while the consumer is quiet.
    let spec = ExperimentSpec { duration_s: 0.2, ..ExperimentSpec::default() };
    h.start(1, &spec, Pacing::Paced);
    assert_eq!(rings(&mut h, 50), 50, "arming and running: every tick rings");
    h.run_until_ended(1, 2000, |_| 0);
    bell.set_quiet(false);
    assert_eq!(rings(&mut h, 10), 10);

    // An unpaced run does not ring, and says so: its consumer polls instead of waiting.
    assert!(bell.ringing());
    h.start(2, &spec, Pacing::Unpaced);
    let mut silent = false;
    for _ in 0..5000 {
        h.tick();
        silent |= !bell.ringing();
        if h.ended(2).is_some() {
            break;
        }
    }
    assert!(silent && h.ended(2).is_some(), "an unpaced run says it does not ring");
    rings(&mut h, 20);
    assert!(bell.ringing(), "idle on the paced arm again: it rings");
}
