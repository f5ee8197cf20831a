//! Realtime runs: each rig's runner takes the next job its lease admits, starts it on the
//! arm under the lease's lock, waits for the drain's result, and records the run (with its
//! digital twin on a real rig).

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use rt_core::rt::timing::Summary;
use rt_core::rt::{Experiment, Outcome};

use super::error::{JobError, JobResult};
use super::lease::Admit;
use super::scheduler::{fail, finish, Ending, JobHandle, Jobs, BOOKING_ENDED, BOOKING_STARTED};
use super::twin;
use crate::domain::ExperimentId;
use crate::dto::{MetricsDto, Status, TimingDto, TwinDto};
use crate::live::wire::EventFrame;
use crate::rig::{Pick, Rig};
use crate::store::Fault;

impl Jobs {
    /// Whether queued realtime job `id` may start now (its lease).
    fn pick(&self, rig: &str, id: ExperimentId) -> Pick {
        let Some(h) = self.handle(id) else { return Pick::Drop };
        let Some(stamp) = h.stamp else { return Pick::Run };
        let ms = (h.spec.duration_s * 1000.0) as i64 + 1000;
        match self.leases.get(rig).admits(stamp, self.leases.now_ms(), ms) {
            Admit::Now => Pick::Run,
            Admit::Later => Pick::Wait,
            Admit::Never => Pick::Drop,
        }
    }

    pub(super) async fn rig_runner(self: Arc<Self>, rig: Arc<Rig>) {
        loop {
            self.queue_events(&rig);
            let (id, pick) = rig.next_job(|id| self.pick(rig.id(), id)).await;
            let Some(h) = self.handle(id) else {
                rig.job_done();
                continue;
            };
            if pick == Pick::Drop {
                let why = "its booking ended before it could run";
                let _ = self.end(&h, finish(Status::Cancelled, why, None, None, Some(BOOKING_ENDED))).await;
                continue;
            }
            if !self.shutting_down.load(Ordering::Acquire) {
                self.queue_events(&rig);
                if let Err(e) = self.run_realtime(&rig, &h).await {
                    tracing::error!(id = id.0, error = %e, "realtime job failed to record");
                }
            }
            rig.job_done();
        }
    }

    /// Every job waiting in `rig`'s queue hears its position and ETA.
    fn queue_events(&self, rig: &Rig) {
        for (pos, id) in rig.queued().into_iter().enumerate() {
            let mut e = EventFrame::new(rig.id(), "queue", Some(id));
            e.status = Some("queued".into());
            e.detail = serde_json::json!({"queue_position": pos, "eta_s": self.eta(id)});
            self.bus.event(e);
        }
    }

    async fn run_realtime(&self, rig: &Rig, h: &Arc<JobHandle>) -> JobResult<()> {
        let spec = h.spec.clone();
        let id = h.id;
        let pacing = rig.pacing();
        // A simulated rig runs each experiment on a fresh arm (its seed); a real rig on its own.
        let hardware = rig.kind().is_hardware();
        let exp = tokio::task::spawn_blocking(move || {
            if hardware {
                Experiment::with_backend(id.to_loop(), &spec, None)
            } else {
                Experiment::simulated(id.to_loop(), &spec, pacing)
            }
        })
        .await
        .map_err(|e| JobError::Internal(e.to_string()))??;
        if let Some(why) = self.storage_refusal(h) {
            return self.end(h, fail(&why)).await;
        }
        // A run stopped just before this one may still be ramping the arm down.
        rig.wait_until_stopped(std::time::Duration::from_secs(30)).await;
        let before = rig.snapshot().timing;
        self.store.set_running(h.id).await?;
        h.status.send_replace(Status::Running);
        *h.started.lock().expect("started lock") = Some(Instant::now());
        self.started_event(h);
        let t0 = Instant::now();
        let target = h.spec.trajectory.target();
        // The run's video, from its first sample to its last (none kept with a budget of 0).
        let mut policy = self.camera_record();
        policy.budget_bytes = policy.budget_bytes.min(h.video_bytes.load(Ordering::Acquire));
        let video = rig.camera().filter(|_| policy.budget_bytes > 0).map(|c| c.begin(id, self.store.clone(), policy));
        // The lease is checked, and the run started, under the lease's lock: a change of
        // hands comes wholly before (refused here) or after (it stops the run it finds).
        let started = {
            let lease = self.leases.dispatch(rig.id());
            let ms = (h.spec.duration_s * 1000.0) as i64;
            let admit = match (&lease, h.stamp) {
                (Some(l), Some(s)) => l.admits(s, self.leases.now_ms(), ms),
                _ => Admit::Now,
            };
            match admit {
                Admit::Never => Err(Some(BOOKING_ENDED)),
                Admit::Later => Err(Some(BOOKING_STARTED)),
                Admit::Now if h.cancel.load(Ordering::Acquire) => Err(*h.stop_cause.lock().expect("cause lock")),
                Admit::Now => Ok(rig.run(exp, h.progress.clone(), target)),
            }
        };
        let rx = match started {
            Ok(Ok(rx)) => rx,
            Ok(Err(e)) => return self.end(h, fail(&e.to_string())).await,
            Err(Some(cause)) => {
                let detail = format!("not started: {cause}");
                return self.end(h, finish(Status::Cancelled, &detail, None, None, Some(cause))).await;
            }
            Err(None) => {
                return self.end(h, finish(Status::Cancelled, "cancelled before it started", None, None, None)).await
            }
        };
        let res = rx.await.map_err(|_| JobError::Internal("the rig's drain stopped".into()))?;
        let wall = t0.elapsed().as_secs_f64();
        if let Some(v) = video {
            let kept = v.finish(&self.store, res.recorded).await;
            tracing::debug!(id = id.0, frames = kept.frames, bytes = kept.bytes, dropped = kept.dropped, "video kept");
        }
        let twin = match hardware && res.recorded > 0 && h.storage_fault().is_none() {
            true => self.twin(h, res.offset, res.recorded).await,
            false => None,
        };
        let after = rig.snapshot().timing;
        let wake = after.wake_latency.since(&before.wake_latency);
        let comp = after.compute.since(&before.compute);
        let timing = TimingDto {
            mode: "realtime".into(),
            ticks: res.recorded,
            wall_s: wall,
            realtime_factor: res.recorded as f64 * rt_core::params::TS / wall.max(1e-9),
            wake_latency_us: Some(Summary::from(&wake).into()),
            compute_us: Some(Summary::from(&comp).into()),
            overruns: Some(after.overruns - before.overruns),
        };
        let f = match res.outcome {
            _ if h.storage_fault().is_some() => {
                let cause = h.storage_fault().map_or("storage", Fault::cause);
                finish(Status::Failed, &format!("{cause}; the arm was stopped safely"), None, Some(timing), Some(cause))
            }
            Ok(Outcome::Succeeded) => {
                let mut m = MetricsDto::from(res.metrics);
                m.twin_error = twin.as_ref().map(|(t, _)| t.error);
                finish(Status::Succeeded, "", Some(m), Some(timing), None)
            }
            Ok(Outcome::Aborted) if h.stop_cause.lock().expect("cause lock").is_some() => {
                let cause = h.stop_cause.lock().expect("cause lock").unwrap_or(BOOKING_ENDED);
                let detail = format!("{cause}; the arm was stopped safely");
                finish(Status::Aborted, &detail, None, Some(timing), Some(cause))
            }
            Ok(Outcome::Aborted) if self.shutting_down.load(Ordering::Acquire) => finish(
                Status::Aborted,
                "the gateway shut down; the arm was stopped safely",
                None,
                Some(timing),
                Some("aborted by shutdown"),
            ),
            Ok(Outcome::Aborted) => finish(
                Status::Cancelled,
                "cancelled while running; the arm was stopped safely",
                None,
                Some(timing),
                None,
            ),
            Ok(Outcome::Failed(reason)) => finish(Status::Failed, reason, None, Some(timing), Some(reason)),
            Err(reason) => {
                finish(Status::Failed, reason, None, None, Some(&format!("the rig refused to start: {reason}")))
            }
        };
        self.end(h, Ending { twin, ..f }).await
    }

    /// The digital twin of the realtime run `h` on a real rig: its prediction of the
    /// `recorded` ticks from start angle `offset`, compared with the stored measurement.
    /// None (logged) if it cannot be made; the run's own record never depends on it.
    async fn twin(&self, h: &JobHandle, offset: f64, recorded: u64) -> Option<(TwinDto, Vec<rt_core::sample::Sample>)> {
        let t0 = Instant::now();
        let spec = h.spec.clone();
        let predicted = tokio::task::spawn_blocking(move || twin::predict(&spec, offset, recorded)).await;
        let predicted = match predicted {
            Ok(Ok(p)) => p,
            Ok(Err(e)) => {
                tracing::warn!(id = h.id.0, error = %e, "no digital twin for this run");
                return None;
            }
            Err(e) => {
                tracing::warn!(id = h.id.0, error = %e, "the digital twin's thread failed");
                return None;
            }
        };
        // The measured record is read back from the store: wait until its last samples are
        // committed.
        if let Err(e) = self.store.flush().await {
            tracing::warn!(id = h.id.0, error = %e, "no digital twin: the record cannot be read back");
            return None;
        }
        let mut cmp = twin::Compare::new(h.spec.trajectory.target() + offset);
        let mut pages = std::pin::pin!(self.store.samples(h.id));
        let mut next = predicted.iter().peekable();
        while let Some(page) = futures::StreamExt::next(&mut pages).await {
            let page = match page {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(id = h.id.0, error = %e, "no digital twin: the record cannot be read back");
                    return None;
                }
            };
            for m in &page {
                while next.next_if(|t| t.seq < m.seq).is_some() {}
                if let Some(t) = next.next_if(|t| t.seq == m.seq) {
                    cmp.push(m, t);
                }
            }
        }
        let summary = cmp.finish(offset, predicted.len() as u64);
        tracing::info!(
            id = h.id.0,
            ticks = predicted.len(),
            ms = t0.elapsed().as_secs_f64() * 1e3,
            theta_m_rms_rad = summary.error.theta_m_rms_rad,
            "digital twin compared"
        );
        Some((summary, predicted))
    }
}
