//! Batch runs: simulated rigs' experiments run unpaced on a pool of workers, concurrently,
//! each worker on a thread of its own at a lower priority (`sim_thread.rs`), their samples
//! stored and scored as they are made.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use rt_core::runner::{run_with_prepared, Prepared};

use super::error::JobResult;
use super::scheduler::{fail, finish, JobHandle, Jobs};
use super::sim_thread::SimThread;
use crate::dto::{Status, TimingDto};
use crate::store::{Fault, Recorder};

/// Samples per store batch from a batch worker: three blocks, so that the paper's 5 s run
/// is one write of the writer (issue 30: each is a round trip to SQLite's thread). The
/// writer's queue holds 1 024 writes, so a stalled disk holds at most about 170 MB of them
/// (56 bytes a sample), three times what one block a write did.
const BATCH: usize = 3 * crate::store::blocks::BLOCK;

impl Jobs {
    /// The arm's model and observer design (`Prepared::new(spec)`), built once per arm.
    fn prepared(&self, spec: &rt_core::experiment::ExperimentSpec) -> Arc<Prepared> {
        let key = format!("{:?}|{:?}|{:?}|{:?}", spec.plant, spec.arm, spec.sensors, spec.payload);
        if let Some(m) = self.models.0.lock().expect("models lock").get(&key) {
            return m.clone();
        }
        let m = Arc::new(Prepared::new(spec));
        let mut all = self.models.0.lock().expect("models lock");
        if all.len() >= super::caches::MODELS {
            all.clear();
        }
        all.insert(key, m.clone());
        m
    }

    pub(super) async fn batch_worker(self: Arc<Self>, n: usize) {
        let sim = SimThread::spawn(format!("batch-sim-{n}"), self.batch_nice);
        loop {
            let next = self.batch.lock().expect("batch lock").pop_front();
            let Some(id) = next else {
                self.batch_notify.notified().await;
                continue;
            };
            if self.batch.lock().expect("batch lock").front().is_some() {
                self.batch_notify.notify_one();
            }
            let Some(h) = self.handle(id) else { continue };
            if let Err(e) = self.run_batch(&h, sim.as_ref()).await {
                tracing::error!(id = id.0, error = %e, "batch job failed to record");
            }
        }
    }

    async fn run_batch(self: &Arc<Self>, h: &Arc<JobHandle>, sim: Option<&SimThread>) -> JobResult<()> {
        if self.shutting_down.load(Ordering::Acquire) {
            return Ok(()); // stays queued; resumes after a restart
        }
        if let Some(why) = self.storage_refusal(h) {
            return self.end(h, fail(&why)).await;
        }
        let picked = Instant::now();
        self.store.set_running(h.id).await?;
        h.status.send_replace(Status::Running);
        *h.started.lock().expect("started lock") = Some(Instant::now());
        self.started_event(h);
        let mut rec = Recorder::new(h.id, self.store.sink(), h.spec.trajectory.target(), BATCH);
        let job = h.clone();
        let t0 = Instant::now();
        let models = self.clone();
        let work = move || {
            let mut store_error = None;
            let prep = models.prepared(&job.spec);
            let r = run_with_prepared(&job.spec, &prep, |s| {
                if let Err(e) = rec.push(s) {
                    store_error = Some(e);
                    return false;
                }
                if rec.count().is_multiple_of(BATCH as u64) {
                    job.progress.store(s.seq + 1, Ordering::Relaxed);
                }
                !job.cancel.load(Ordering::Relaxed)
            });
            let done = rec.finish();
            job.progress.store(done.count, Ordering::Relaxed);
            (r, (done.count, done.metrics), store_error.or(done.error))
        };
        let result = match sim {
            Some(t) => t.run(work).await.map_err(|e| e.to_string()),
            None => tokio::task::spawn_blocking(work).await.map_err(|e| format!("the simulation panicked: {e}")),
        };
        let ran = t0.elapsed();
        let wall = ran.as_secs_f64();
        let f = match result {
            _ if h.storage_fault().is_some() => fail(h.storage_fault().map_or("storage", Fault::cause)),
            Err(e) => fail(&e),
            Ok((Err(e), _, _)) => fail(&e.to_string()),
            Ok((_, _, Some(e))) => fail(&format!("samples could not be stored: {e}")),
            Ok((Ok(_), (ticks, m), None)) => {
                let timing = TimingDto {
                    mode: "batch".into(),
                    ticks,
                    wall_s: wall,
                    realtime_factor: ticks as f64 * rt_core::params::TS / wall.max(1e-9),
                    wake_latency_us: None,
                    compute_us: None,
                    overruns: None,
                };
                if ticks == h.ticks {
                    let rate = wall / h.spec.duration_s.max(1e-9);
                    let old = f64::from_bits(self.batch_rate.load(Ordering::Relaxed));
                    self.batch_rate.store((0.8 * old + 0.2 * rate).to_bits(), Ordering::Relaxed);
                    finish(Status::Succeeded, "", Some(m.into()), Some(timing), None)
                } else if self.shutting_down.load(Ordering::Acquire) {
                    finish(Status::Aborted, "the gateway shut down", None, Some(timing), Some("aborted by shutdown"))
                } else {
                    finish(Status::Cancelled, "cancelled while running", None, Some(timing), None)
                }
            }
        };
        // The end waits for the writer (every sample, then the record's end committed): on a
        // task of its own, so that this worker simulates the next job meanwhile (issue 30: a
        // worker spent half its time waiting there). The job stays live, and running, until
        // its end is stored: shutdown waits for it like for any running job.
        let succeeded = f.status == Status::Succeeded;
        let (me, h) = (self.clone(), h.clone());
        tokio::spawn(async move {
            let t_end = Instant::now();
            let r = me.end(&h, f).await;
            match r {
                Ok(()) if succeeded => {
                    let admission = std::time::Duration::from_nanos(h.admission_ns.load(Ordering::Relaxed));
                    // The queue ends when a worker picks the job; setting it running is the
                    // end's counterpart (a write awaited), counted with the end.
                    let queue = picked.saturating_duration_since(h.queued);
                    let end = t_end.elapsed() + (t0 - picked);
                    me.phases.add(admission, queue, ran, end);
                }
                Ok(()) => {}
                Err(e) => tracing::error!(id = h.id.0, error = %e, "batch job failed to record its end"),
            }
        });
        Ok(())
    }
}
