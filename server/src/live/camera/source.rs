//! A camera's source task: runs the configured source until it fails, marks the camera lost
//! with why, and tries again with a backoff (0.5 s doubling to 5 s, back to 0.5 s once
//! frames flowed). [`Intake`] is what every source hands its frames to: it thins them to
//! the configured rate, checks that each is a JPEG image, stamps and publishes it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use rt_core::rt::clock::monotonic_ns;

use super::Camera;
use super::{jpeg, synthetic, CameraSource};

/// A source that gives no frame for this long is lost ("stalled").
pub const STALL: Duration = Duration::from_secs(3);
/// Frames in a row that are not JPEG images before the camera is called lost.
const BAD_LIMIT: u32 = 10;
const MIN_BACKOFF: Duration = Duration::from_millis(500);
const MAX_BACKOFF: Duration = Duration::from_secs(5);

/// Runs `cam`'s source for the gateway's life.
pub async fn run(cam: Arc<Camera>) {
    let mut backoff = MIN_BACKOFF;
    loop {
        let before = cam.counters.frames.load(std::sync::atomic::Ordering::Relaxed);
        let why = match cam.config.source.clone() {
            CameraSource::Synthetic => synthetic_loop(&cam).await,
            CameraSource::Mjpeg(url) => super::mjpeg::run(&cam, &url).await,
            CameraSource::Rtsp(url) => super::rtsp::run(&cam, &url).await,
            CameraSource::V4l2(dev) => super::device::run(&cam, &dev).await,
        };
        if cam.counters.frames.load(std::sync::atomic::Ordering::Relaxed) > before {
            backoff = MIN_BACKOFF;
        }
        cam.lost(&why);
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// Draws the simulated arm `fps` times a second, on a blocking thread (a frame is a few ms
/// of drawing and encoding).
async fn synthetic_loop(cam: &Arc<Camera>) -> String {
    let period = Duration::from_nanos(1_000_000_000 / u64::from(cam.config.fps.max(1)));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let (w, h) = (cam.config.width, cam.config.height);
    // Drawn here, on demand: live from the start.
    cam.still_live(w, h);
    loop {
        tick.tick().await;
        if !cam.wanted() {
            cam.idle();
            continue;
        }
        let c = cam.clone();
        let made = tokio::task::spawn_blocking(move || {
            let mono = monotonic_ns();
            let seq = c.next_seq();
            synthetic::render(&c.rig, &c.pose(), seq, mono, w, h).map(|j| (j, mono, seq))
        })
        .await;
        match made {
            Ok(Ok((jpeg, mono, seq))) => cam.publish_numbered(seq, jpeg, w, h, mono),
            Ok(Err(e)) => return e.to_string(),
            Err(e) => return format!("the drawing thread failed: {e}"),
        }
    }
}

/// Where a source's frames go in.
pub(crate) struct Intake<'a> {
    cam: &'a Camera,
    min_gap_ns: u64,
    last_ns: Option<u64>,
    bad: u32,
    last_frame: Instant,
}

impl<'a> Intake<'a> {
    pub fn new(cam: &'a Camera) -> Self {
        Self {
            cam,
            min_gap_ns: 1_000_000_000 / u64::from(cam.config.fps.max(1)),
            last_ns: None,
            bad: 0,
            last_frame: Instant::now(),
        }
    }

    /// A frame as it arrived. Err: the source sends what is not JPEG, frame after frame.
    pub fn offer(&mut self, data: Bytes) -> Result<(), String> {
        let now = monotonic_ns();
        self.last_frame = Instant::now();
        // Thinned to the configured rate, with a 10 % allowance for a source's jitter.
        if self.last_ns.is_some_and(|l| now < l + self.min_gap_ns * 9 / 10) {
            return Ok(());
        }
        match jpeg::dimensions(&data) {
            Ok((w, h)) => {
                self.bad = 0;
                self.last_ns = Some(now);
                self.cam.publish(data, w, h, now);
                Ok(())
            }
            Err(e) => {
                self.cam.bad_frame();
                self.bad += 1;
                if self.bad >= BAD_LIMIT {
                    return Err(format!("the camera sends what is not a JPEG image ({e})"));
                }
                Ok(())
            }
        }
    }

    /// An RGB image decoded from a video stream: encoded and published (arrived at `mono`).
    pub fn offer_rgb(&mut self, rgb: &[u8], width: u32, height: u32, mono: u64) -> Result<(), String> {
        self.last_frame = Instant::now();
        if self.last_ns.is_some_and(|l| mono < l + self.min_gap_ns * 9 / 10) {
            return Ok(());
        }
        // Decoded all the same (the next pictures depend on this one), encoded only for
        // someone; the camera stays live.
        if !self.cam.wanted() {
            self.last_ns = Some(mono);
            self.cam.idle();
            self.cam.still_live(width, height);
            return Ok(());
        }
        let jpeg = jpeg::encode_rgb(rgb, width, height).map_err(|e| e.to_string())?;
        self.last_ns = Some(mono);
        self.cam.publish(jpeg, width, height, mono);
        Ok(())
    }

    /// How long since the last frame arrived.
    pub fn quiet_for(&self) -> Duration {
        self.last_frame.elapsed()
    }

    /// Why a source that went quiet is lost.
    pub fn stalled(&self) -> String {
        format!("no frame for {} s (the camera stalled)", STALL.as_secs())
    }
}
