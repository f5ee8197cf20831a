//! The tick never allocates or frees: a counting global allocator around the steady-state
//! loop, through a whole experiment (arming, running, settling, the end and hand-back of the
//! experiment) and through a trip and safe stop.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

thread_local! {
    // Only the thread under test counts (tests run in parallel threads).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if COUNTING.with(Cell::get) {
            FREES.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static A: Counting = Counting;

use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rt::*;
use rt_core::sim::SimArm;
use rt_core::trajectory::TrajectorySpec;

fn counted(f: impl FnOnce()) -> (u64, u64) {
    ALLOCS.store(0, Ordering::SeqCst);
    FREES.store(0, Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    (ALLOCS.load(Ordering::SeqCst), FREES.load(Ordering::SeqCst))
}

#[test]
fn the_tick_does_not_allocate() {
    let spec = ExperimentSpec::default();
    let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, 0, 4);
    let clock = ManualClock::new(0);
    let cfg = LoopConfig { latency_log: 10_000, ..LoopConfig::default() };
    let (mut lp, mut ports) =
        RtLoop::new(Box::new(SimBackend::new(arm, Pacing::Paced)), Payload::default(), cfg, clock.clone());
    // Everything that allocates happens out here: building experiments and sending them.
    let noise = ExperimentSpec {
        trajectory: TrajectorySpec::Noise { rms_rad: 0.01, f_lo_hz: 0.3, f_hi_hz: 25.0 },
        duration_s: 1.0,
        ..ExperimentSpec::default()
    };
    ports.send(RtCommand::Start(Experiment::simulated(1, &spec, Pacing::Paced).unwrap())).unwrap();
    let second = Experiment::simulated(2, &noise, Pacing::Paced).unwrap();

    let step = |lp: &mut RtLoop<ManualClock>, ports: &RtPorts, n: usize| {
        for _ in 0..n {
            let d = lp.next_deadline().unwrap_or(clock.now_ns() + TICK_NS);
            clock.set(d + 50_000);
            ports.beat(d);
            lp.step(d + 50_000);
        }
    };
    // A consumer on the doorbell, so that the tick's ring really unparks a thread. It counts
    // the wakes it sees before `stop`; its park times out only after a minute, so a wake
    // within the test's deadline is a ring's (or the token a ring left while it was not yet
    // parked: a consumer the scheduler starts late still sees the ticks' rings).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let woken = std::sync::Arc::new(AtomicU64::new(0));
    let (registered_tx, registered) = std::sync::mpsc::channel();
    let consumer = {
        let (bell, stop, woken) = (ports.doorbell.clone(), stop.clone(), woken.clone());
        std::thread::spawn(move || {
            assert!(bell.register_current());
            registered_tx.send(()).unwrap();
            loop {
                bell.wait(std::time::Duration::from_secs(60));
                if stop.load(Ordering::Acquire) {
                    break;
                }
                woken.fetch_add(1, Ordering::Release);
            }
        })
    };
    // Parked before the first tick: otherwise a slow thread start leaves the ticks' rings
    // with no one to wake, and the consumer sees `stop` before it ever waits.
    registered.recv_timeout(std::time::Duration::from_secs(20)).expect("the consumer registered");
    let (allocs, frees) = counted(|| step(&mut lp, &ports, 3000));
    assert_eq!((allocs, frees), (0, 0), "a 5 s experiment from idle to done");
    assert_eq!(lp.phase(), Phase::Idle);
    assert!(lp.latency_log().len() >= 3000);

    // An identification experiment (multisine trajectory) straight after.
    ports.collect_garbage();
    ports.send(RtCommand::Start(second)).unwrap();
    let (allocs, frees) = counted(|| step(&mut lp, &ports, 600));
    assert_eq!((allocs, frees), (0, 0), "a noise experiment");
    assert_eq!(lp.phase(), Phase::Idle);
    // The ticks rang: the consumer wakes (however late the scheduler runs it).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while woken.load(Ordering::Acquire) == 0 {
        assert!(std::time::Instant::now() < deadline, "the doorbell woke its consumer within 30 s");
        std::thread::yield_now();
    }
    stop.store(true, Ordering::Release);
    ports.doorbell.ring();
    consumer.join().unwrap();
}

#[test]
fn a_trip_and_safe_stop_do_not_allocate() {
    let spec = ExperimentSpec::default();
    let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, 0, 4);
    let clock = ManualClock::new(0);
    let (mut lp, mut ports) = RtLoop::new(
        Box::new(SimBackend::new(arm, Pacing::Paced)),
        Payload::default(),
        LoopConfig::default(),
        clock.clone(),
    );
    ports.send(RtCommand::Start(Experiment::simulated(1, &spec, Pacing::Paced).unwrap())).unwrap();
    let tick = |lp: &mut RtLoop<ManualClock>, ports: &RtPorts| {
        clock.advance(TICK_NS);
        ports.beat(clock.now_ns());
        lp.step(clock.now_ns());
    };
    for _ in 0..200 {
        tick(&mut lp, &ports);
    }
    ports.send(RtCommand::EStop).unwrap();
    let (allocs, frees) = counted(|| {
        for _ in 0..400 {
            tick(&mut lp, &ports);
        }
    });
    assert_eq!((allocs, frees), (0, 0));
    assert_eq!(lp.phase(), Phase::Faulted);
    assert!(ports.collect_garbage() >= 2, "the experiment and the replaced backend came back");
}
