//! The drain's ordering invariant, stepped by hand.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rt::{Experiment, LoopConfig, Outcome, Pacing, RtCommand, RtLoop, RtPorts};
use tokio::sync::oneshot;

use super::control::idle_arm;
use super::drain::{handle_events, Active, Drain};
use crate::live::hub::Live;
use crate::store::{NewExperiment, Recorder, Store};
use rt_core::rt::{Clock, ManualClock, TICK_NS};

/// The loop may push an experiment's last samples and then its end between two pumps of
/// the drain. Here the whole experiment happens between two pumps: handling its end must
/// still store every sample (this once lost the tail of unpaced runs).
#[tokio::test(flavor = "multi_thread")]
async fn an_experiment_that_ends_between_two_pumps_keeps_every_sample() {
    let dir = std::env::temp_dir().join(format!("rig-gw-drain-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = Store::open(&dir).await.unwrap();
    let spec = ExperimentSpec { duration_s: 0.2, ..ExperimentSpec::default() };
    let new = NewExperiment {
        rig: "sim".into(),
        owner: "test".into(),
        pacing: "realtime".into(),
        request: "{}".into(),
        derived: "{}".into(),
        stability: "{}".into(),
        ticks: spec.ticks(),
        note: None,
        audit: None,
    };
    let id = store.insert(new).await.unwrap();

    // Run the whole experiment by hand, reading nothing.
    let clock = ManualClock::new(1_000_000_000);
    let payload = Payload::default();
    let (mut lp, ports) = RtLoop::new(idle_arm(&payload), payload, LoopConfig::default(), clock.clone());
    let RtPorts { mut commands, samples, events, garbage, heartbeat, doorbell, .. } = ports;
    let exp = Experiment::simulated(id.to_loop(), &spec, Pacing::Unpaced).unwrap();
    let (done, result) = oneshot::channel();
    let active = Arc::new(Mutex::new(Some(Active {
        rec: Recorder::new(id, store.sink(), spec.trajectory.target(), 500),
        target: spec.trajectory.target(),
        offset: 0.0,
        progress: Arc::new(AtomicU64::new(0)),
        done: Some(done),
    })));
    assert!(commands.push(RtCommand::Start(exp)).is_ok());
    let mut ticks = 0;
    while ticks < 5 || lp.phase() != rt_core::rt::Phase::Idle {
        clock.advance(TICK_NS);
        heartbeat.store(clock.now_ns(), Ordering::Release);
        lp.step(clock.now_ns());
        ticks += 1;
        assert!(ticks < 10_000, "the experiment never ended");
    }

    let live = Live::new(&["sim".to_string()]);
    let mut d = Drain {
        rig: "sim".into(),
        samples,
        events,
        garbage,
        heartbeat,
        doorbell,
        active,
        stop: Arc::new(AtomicBool::new(false)),
        live_tx: live.start_hub("sim", None),
        live: live.clone(),
        camera: None,
    };
    // The events first, as if the pump before them had found the ring empty.
    tokio::task::spawn_blocking(move || handle_events(&mut d)).await.unwrap();
    let r = result.await.unwrap();
    assert!(matches!(r.outcome, Ok(Outcome::Succeeded)), "{:?}", r.outcome);
    assert_eq!(r.recorded, spec.ticks());
    crate::testing::until("the samples stored", 10, || async {
        (store.sample_count(id).await.unwrap() >= spec.ticks()).then_some(())
    })
    .await;
    assert_eq!(store.sample_count(id).await.unwrap(), spec.ticks());
    let _ = std::fs::remove_dir_all(&dir);
}
