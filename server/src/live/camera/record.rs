//! A realtime run's video: the frames of its time span kept with its record.
//!
//! The run's job starts a capture before the arm starts ([`Camera::begin`]); the drain marks
//! the CLOCK_MONOTONIC time of the run's first recorded sample ([`Camera::mark_start`]), its
//! t = 0; from then every published frame (thinned to `record_fps`) is stamped with its `t`
//! on the samples' time base and sent to a task that writes batches through the store's
//! writer. The job ends the capture after the drain's result ([`Capture::finish`]): the
//! frames after the run's last sample are dropped, the rest written before the record's
//! final status, so a client that sees the run end can read its video. A size budget per run
//! (`[storage] camera_mb_per_run`) bounds it: frames over it are not kept, and counted.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use tokio::sync::mpsc;

use super::{CamFrame, Camera};
use crate::domain::ExperimentId;
use crate::store::{Store, StoredFrame};

/// Frames written per transaction.
const BATCH: usize = 8;
/// Frames that may wait for the writer; more are not kept (counted).
const QUEUE: usize = 64;

pub use crate::config::camera::RecordPolicy;

/// A capture in progress, held by the camera (frames go in) and by the job (its end).
#[derive(Debug)]
pub(crate) struct Capture {
    experiment: u64,
    /// CLOCK_MONOTONIC of the run's t = 0, once the drain saw it.
    t0_ns: Option<u64>,
    pacer: super::Pacer,
    bytes: u64,
    budget: u64,
    next_seq: u32,
    dropped: u64,
    tx: mpsc::Sender<StoredFrame>,
}

/// What a finished capture kept.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Kept {
    pub frames: u64,
    pub bytes: u64,
    /// Frames not kept: over the budget, or the writer behind.
    pub dropped: u64,
}

/// The job's end of a capture.
#[derive(Debug)]
pub struct Recording {
    cam: Arc<Camera>,
    id: ExperimentId,
    experiment: u64,
    writer: Option<tokio::task::JoinHandle<(u64, u64)>>,
}

impl Drop for Recording {
    /// A run that never started: its capture ends with it (after [`Recording::finish`]
    /// there is none left).
    fn drop(&mut self) {
        let mut g = self.cam.recording.lock().expect("recording lock");
        let _ = g.take_if(|c| c.experiment == self.experiment);
    }
}

impl Camera {
    /// Starts recording experiment `id`'s video (its frames from its first sample on).
    pub fn begin(self: &Arc<Self>, id: ExperimentId, store: Store, policy: RecordPolicy) -> Recording {
        let (tx, rx) = mpsc::channel(QUEUE);
        let experiment = id.to_loop();
        *self.recording.lock().expect("recording lock") = Some(Capture {
            experiment,
            t0_ns: None,
            pacer: super::Pacer::new(policy.fps),
            bytes: 0,
            budget: policy.budget_bytes,
            next_seq: 0,
            dropped: 0,
            tx,
        });
        let writer = tokio::spawn(write_frames(store, id, rx, self.clone()));
        Recording { cam: self.clone(), id, experiment, writer: Some(writer) }
    }

    /// The drain saw run `experiment`'s first recorded sample, woken at `wake_ns`.
    pub(super) fn mark_start(&self, experiment: u64, wake_ns: u64) {
        if let Some(c) = self.recording.lock().expect("recording lock").as_mut() {
            if c.experiment == experiment && c.t0_ns.is_none() {
                c.t0_ns = Some(wake_ns);
            }
        }
    }

    /// Keeps `f` if a run is being recorded and it falls in the run's span.
    pub(super) fn record(&self, f: &CamFrame) {
        let mut g = self.recording.lock().expect("recording lock");
        let Some(c) = g.as_mut() else { return };
        let Some(t0) = c.t0_ns else { return };
        if f.mono_ns < t0 || !c.pacer.take(f.mono_ns) {
            return;
        }
        let len = f.jpeg.len() as u64;
        if c.bytes + len > c.budget {
            c.dropped += 1;
            self.counters.not_recorded.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let frame = StoredFrame {
            seq: c.next_seq,
            t: (f.mono_ns - t0) as f64 * 1e-9,
            width: f.width,
            height: f.height,
            data: f.jpeg.clone(),
        };
        if c.tx.try_send(frame).is_err() {
            c.dropped += 1;
            self.counters.not_recorded.fetch_add(1, Ordering::Relaxed);
            return;
        }
        c.next_seq += 1;
        c.bytes += len;
    }
}

impl Recording {
    /// Ends the capture once the run's `samples` are all recorded: the frames queued are
    /// written, those after the run's last sample removed, before this returns.
    pub async fn finish(mut self, store: &Store, samples: u64) -> Kept {
        let last_t = samples.saturating_sub(1) as f64 * rt_core::params::TS;
        // Dropping the capture closes the channel: the writer ends after what is queued.
        let dropped = {
            let mut g = self.cam.recording.lock().expect("recording lock");
            g.take_if(|c| c.experiment == self.experiment).map_or(0, |c| c.dropped)
        };
        let (mut frames, mut bytes) = match self.writer.take() {
            Some(w) => w.await.unwrap_or((0, 0)),
            None => (0, 0),
        };
        let id = self.id;
        match store.trim_frames(id, last_t).await {
            Ok((n, b)) => {
                frames = frames.saturating_sub(n);
                bytes = bytes.saturating_sub(b);
            }
            Err(e) => tracing::warn!(id = id.0, error = %e, "frames after the run's end not removed"),
        }
        Kept { frames, bytes, dropped }
    }
}

/// Writes a capture's frames in batches; (frames, bytes) written.
async fn write_frames(
    store: Store,
    id: ExperimentId,
    mut rx: mpsc::Receiver<StoredFrame>,
    cam: Arc<Camera>,
) -> (u64, u64) {
    let (mut frames, mut bytes) = (0u64, 0u64);
    let mut batch = Vec::with_capacity(BATCH);
    loop {
        let n = rx.recv_many(&mut batch, BATCH).await;
        if n == 0 {
            break;
        }
        let b = std::mem::take(&mut batch);
        let (nf, nb) = (b.len() as u64, b.iter().map(|f| f.data.len() as u64).sum::<u64>());
        match store.insert_frames(id, b).await {
            Ok(()) => {
                frames += nf;
                bytes += nb;
                cam.counters.recorded.fetch_add(nf, Ordering::Relaxed);
            }
            Err(e) => {
                cam.counters.not_recorded.fetch_add(nf, Ordering::Relaxed);
                tracing::warn!(id = id.0, error = %e, "camera frames not stored");
            }
        }
    }
    (frames, bytes)
}
