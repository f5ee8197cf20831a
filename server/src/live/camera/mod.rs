//! Video of each rig: a camera per rig (`[[rigs]] camera = ...`), shown beside the plots,
//! recorded with a realtime run, exported with it.
//!
//! Sources ([`source`]): an MJPEG-over-HTTP camera ([`mjpeg`]), an RTSP camera with H.264
//! ([`rtsp`], retina and openh264), a V4L2 device ([`device`], read by ffmpeg), and for a
//! simulated rig the synthetic camera ([`synthetic`]), which draws the arm from the loop's
//! own samples. Every frame is JPEG once published and is stamped with CLOCK_MONOTONIC when it
//! arrives (the loop's clock, so a frame and the samples of the same instant line up), and
//! with the experiment the arm is running then (its audience: a hidden run is hidden on video
//! too).
//!
//! Fan-out: the latest frame sits in a `tokio::sync::watch` per resolution. A viewer
//! ([`viewer`]) takes the newest frame whenever its connection is ready for one, so a slow
//! viewer skips frames and nobody waits for it; a lower resolution is made once per frame for
//! all its viewers, by a task that lives while it has any. Faults (a source that fails,
//! stalls or sends what is not JPEG) mark the camera lost with why and since when, are
//! counted for /metrics, told as a `camera` event, and retried with a backoff. None of this
//! touches the loop: the drain thread hands the camera the last sample's pose, that is all.

pub mod device;
pub mod draw;
pub mod intake;
pub mod jpeg;
pub mod mjpeg;
pub mod record;
pub mod rtsp;
pub mod source;
pub mod synthetic;
pub mod viewer;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use rt_core::rt::LoopSample;

use super::hub::{Audience, Live};
use super::wire::EventFrame;
use crate::domain::ExperimentId;

/// Lower resolutions a viewer may ask for: 1/2, 1/3, 1/4 of the camera's width and height.
pub const SCALES: std::ops::RangeInclusive<u32> = 1..=4;

pub use crate::config::camera::{CameraConfig, CameraSource};
pub use intake::Pacer;

/// The arm as the last drained sample left it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    pub theta_m: f64,
    pub theta_t: f64,
    pub theta_t_ref: f64,
    /// The sample's time in its run, s.
    pub t: f64,
    /// The experiment running (0: none).
    pub experiment: u64,
    pub wake_ns: u64,
}

/// One published frame, shared by every viewer of its resolution.
#[derive(Debug)]
pub struct CamFrame {
    /// Numbered from 0 when the gateway starts.
    pub seq: u64,
    /// CLOCK_MONOTONIC when it arrived, ns.
    pub mono_ns: u64,
    pub width: u32,
    pub height: u32,
    pub jpeg: Bytes,
    /// The experiment the arm was running (0: none).
    pub experiment: u64,
    /// Who may see it (None: every viewer of the rig).
    pub audience: Option<Arc<Audience>>,
}

/// Whether the camera is giving frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// Started, no frame yet.
    Connecting,
    Live,
    /// Failed, stalled or sending what is not JPEG; retried.
    Lost,
}

impl Health {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Connecting => "connecting",
            Self::Live => "live",
            Self::Lost => "lost",
        }
    }
}

/// What a camera is doing, for the rig's view and the dashboard.
#[derive(Debug, Clone)]
pub struct CamStatus {
    pub health: Health,
    /// Since when (UNIX ms).
    pub since_ms: i64,
    /// Why it is lost (empty otherwise).
    pub detail: String,
    /// The last frame's size.
    pub width: u32,
    pub height: u32,
}

/// Counters for /metrics, per camera.
#[derive(Debug, Default)]
pub struct CamCounters {
    pub frames: AtomicU64,
    pub bytes: AtomicU64,
    pub bad_frames: AtomicU64,
    pub losses: AtomicU64,
    pub viewers: AtomicU64,
    pub frames_sent: AtomicU64,
    pub bytes_sent: AtomicU64,
    pub recorded: AtomicU64,
    pub not_recorded: AtomicU64,
}

type Latest = tokio::sync::watch::Sender<Option<Arc<CamFrame>>>;

/// A rig's camera.
pub struct Camera {
    pub rig: String,
    pub config: CameraConfig,
    live: Arc<Live>,
    /// The latest frame at the camera's own resolution.
    base: Latest,
    /// Lower resolutions being made now, by factor.
    renditions: Mutex<HashMap<u32, Latest>>,
    status: Mutex<CamStatus>,
    pub counters: CamCounters,
    pose: Mutex<Pose>,
    seq: AtomicU64,
    /// The run being recorded.
    recording: Mutex<Option<record::Capture>>,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera").field("rig", &self.rig).field("source", &self.config.source.kind()).finish()
    }
}

impl Camera {
    /// The camera of `rig`, its source started.
    pub fn start(rig: &str, config: CameraConfig, live: Arc<Live>) -> Arc<Self> {
        let cam = Arc::new(Self {
            rig: rig.into(),
            config,
            live,
            base: tokio::sync::watch::Sender::new(None),
            renditions: Mutex::new(HashMap::new()),
            status: Mutex::new(CamStatus {
                health: Health::Connecting,
                since_ms: crate::time::now_ms(),
                detail: String::new(),
                width: 0,
                height: 0,
            }),
            counters: CamCounters::default(),
            pose: Mutex::new(Pose::default()),
            seq: AtomicU64::new(0),
            recording: Mutex::new(None),
        });
        tokio::spawn(source::run(cam.clone()));
        cam
    }

    /// A pass of the drain: the last sample's pose is what the synthetic camera draws and the
    /// run each frame is tagged with; a run's first recorded sample fixes its video's t = 0.
    /// Called off the loop's thread, once a pass.
    pub fn observe(&self, batch: &[LoopSample]) {
        for ls in batch.iter().filter(|ls| ls.phase.recorded() && ls.sample.seq == 0 && ls.experiment != 0) {
            self.mark_start(ls.experiment, ls.wake_ns);
        }
        let Some(ls) = batch.last() else { return };
        let s = &ls.sample;
        *self.pose.lock().expect("pose lock") = Pose {
            theta_m: s.theta_m,
            theta_t: s.theta_t,
            theta_t_ref: s.theta_t_ref,
            t: s.t,
            experiment: ls.experiment,
            wake_ns: ls.wake_ns,
        };
    }

    pub fn pose(&self) -> Pose {
        *self.pose.lock().expect("pose lock")
    }

    pub fn status(&self) -> CamStatus {
        self.status.lock().expect("camera status lock").clone()
    }

    /// The next frame's number.
    pub(crate) fn next_seq(&self) -> u64 {
        self.seq.fetch_add(1, Ordering::Relaxed)
    }

    /// A frame from the source: stamped, tagged, published, recorded if a run is.
    pub(crate) fn publish(&self, jpeg: Bytes, width: u32, height: u32, mono_ns: u64) {
        let seq = self.next_seq();
        self.publish_numbered(seq, jpeg, width, height, mono_ns, None);
    }

    /// [`Self::publish`] of a frame already numbered (the synthetic camera draws its number),
    /// of the run `experiment` if it is known (the synthetic camera's: the pose it drew),
    /// else of the run on the arm now.
    pub(crate) fn publish_numbered(
        &self,
        seq: u64,
        jpeg: Bytes,
        width: u32,
        height: u32,
        mono_ns: u64,
        experiment: Option<u64>,
    ) {
        let experiment = experiment.unwrap_or_else(|| self.pose.lock().expect("pose lock").experiment);
        let audience = ExperimentId::from_loop(experiment).map(|e| self.live.audience(e));
        self.counters.frames.fetch_add(1, Ordering::Relaxed);
        self.counters.bytes.fetch_add(jpeg.len() as u64, Ordering::Relaxed);
        let f = Arc::new(CamFrame { seq, mono_ns, width, height, jpeg, experiment, audience });
        self.set_health(Health::Live, "", Some((width, height)));
        self.record(&f);
        self.base.send_replace(Some(f));
    }

    /// A frame arrived that nobody takes: the camera is live all the same.
    pub(crate) fn still_live(&self, width: u32, height: u32) {
        self.set_health(Health::Live, "", Some((width, height)));
    }

    /// The source failed: shown as lost (the last frame is no longer shown), counted, told.
    pub(crate) fn lost(&self, why: &str) {
        // One outage is one loss: a retry that fails for another reason only renews the why.
        if self.set_health(Health::Lost, why, None) {
            self.counters.losses.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(rig = self.rig, camera = self.config.source.kind(), why, "camera lost");
        }
        self.base.send_replace(None);
    }

    /// A frame the source sent that is not a JPEG image.
    pub(crate) fn bad_frame(&self) {
        self.counters.bad_frames.fetch_add(1, Ordering::Relaxed);
    }

    /// Sets the health (and the why); true if the health changed (then a `camera` event is
    /// sent).
    fn set_health(&self, h: Health, why: &str, size: Option<(u32, u32)>) -> bool {
        let changed = {
            let mut st = self.status.lock().expect("camera status lock");
            if let Some((w, hh)) = size {
                st.width = w;
                st.height = hh;
            }
            if st.health == h && st.detail == why {
                return false;
            }
            // Still lost, for another reason (a retry that fails otherwise): the reason is
            // the newest, the outage the same, since when it began.
            if st.health == h {
                st.detail = why.into();
                return false;
            }
            st.health = h;
            st.detail = why.into();
            st.since_ms = crate::time::now_ms();
            st.clone()
        };
        let mut e = EventFrame::new(&self.rig, "camera", None);
        e.status = Some(changed.health.as_str().into());
        e.detail = serde_json::json!({"detail": changed.detail, "since": crate::time::rfc3339(changed.since_ms),
            "source": self.config.source.kind()});
        self.live.event(e);
        true
    }

    /// Whether anyone takes frames now: a viewer (of any resolution: the scalers watch the
    /// camera's own), a Foxglove subscriber, or a run being recorded. A source that must
    /// encode its frames (the synthetic camera, H.264) skips that work when nobody does.
    pub fn wanted(&self) -> bool {
        self.base.receiver_count() > 0 || self.recording.lock().expect("recording lock").is_some()
    }

    /// Nobody takes frames: the last one is dropped, so that the next viewer is never shown
    /// a stale one.
    pub(crate) fn idle(&self) {
        self.base.send_if_modified(|f| f.take().is_some());
    }

    /// The latest frames at 1/`scale` of the camera's resolution (in [`SCALES`]).
    pub fn subscribe(self: &Arc<Self>, scale: u32) -> tokio::sync::watch::Receiver<Option<Arc<CamFrame>>> {
        if scale <= 1 {
            return self.base.subscribe();
        }
        let mut m = self.renditions.lock().expect("renditions lock");
        if let Some(tx) = m.get(&scale) {
            return tx.subscribe();
        }
        let tx = tokio::sync::watch::Sender::new(None);
        let rx = tx.subscribe();
        m.insert(scale, tx.clone());
        tokio::spawn(scaler(self.clone(), scale, tx));
        rx
    }
}

/// Makes the 1/`scale` resolution of every new frame while anyone watches it.
async fn scaler(cam: Arc<Camera>, scale: u32, tx: Latest) {
    let mut rx = cam.base.subscribe();
    loop {
        if rx.changed().await.is_err() {
            break;
        }
        {
            // Checked under the lock a new viewer subscribes under: none is lost.
            let mut m = cam.renditions.lock().expect("renditions lock");
            if tx.receiver_count() == 0 {
                m.remove(&scale);
                return;
            }
        }
        let Some(f) = rx.borrow_and_update().clone() else {
            tx.send_replace(None);
            continue;
        };
        let data = f.jpeg.clone();
        let made = tokio::task::spawn_blocking(move || jpeg::downscale(&data, scale)).await;
        match made {
            Ok(Ok((jpeg, width, height))) => {
                tx.send_replace(Some(Arc::new(CamFrame {
                    seq: f.seq,
                    mono_ns: f.mono_ns,
                    width,
                    height,
                    jpeg,
                    experiment: f.experiment,
                    audience: f.audience.clone(),
                })));
            }
            Ok(Err(e)) => tracing::debug!(rig = cam.rig, error = %e, "cannot scale a frame"),
            Err(_) => break,
        }
    }
    cam.renditions.lock().expect("renditions lock").remove(&scale);
}
