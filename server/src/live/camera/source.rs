//! A camera's source task: runs the configured source until it fails, marks the camera lost
//! with why, and tries again with a backoff (0.5 s doubling to 5 s, back to 0.5 s once
//! frames flowed). What every source hands its frames to is `intake`.

use std::sync::Arc;
use std::time::Duration;

use rt_core::rt::clock::monotonic_ns;

use super::Camera;
use super::{synthetic, CameraSource};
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
            // The frame shows this pose: it is the run's it was drawn from (its audience's).
            let pose = c.pose();
            synthetic::render(&c.rig, &pose, seq, mono, w, h).map(|j| (j, mono, seq, pose.experiment))
        })
        .await;
        match made {
            Ok(Ok((jpeg, mono, seq, experiment))) => cam.publish_numbered(seq, jpeg, w, h, mono, Some(experiment)),
            Ok(Err(e)) => return e.to_string(),
            Err(e) => return format!("the drawing thread failed: {e}"),
        }
    }
}
