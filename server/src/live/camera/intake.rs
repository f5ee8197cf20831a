//! Where every source's frames go in ([`Intake`]): thinned to the configured rate
//! ([`Pacer`]), checked to be JPEG images of a sane size, stamped and published. A leaf of the
//! camera's sources: `mjpeg`, `rtsp` and `device` use it; `source` runs them.

use std::time::{Duration, Instant};

use axum::body::Bytes;
use rt_core::rt::clock::monotonic_ns;

use super::jpeg;
use super::Camera;

/// A source that gives no frame for this long is lost ("stalled").
pub const STALL: Duration = Duration::from_secs(3);
/// Frames in a row that are not JPEG images before the camera is called lost.
const BAD_LIMIT: u32 = 10;

/// Thins frames to a rate: a frame is taken when it is due, and the next is due a period
/// later (not a period after the frame taken), so a 15 frames/s source thinned to 10 gives
/// 10, not 7.5 (every other frame).
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    gap_ns: u64,
    due_ns: Option<u64>,
}

impl Pacer {
    pub fn new(fps: u32) -> Self {
        Self { gap_ns: 1_000_000_000 / u64::from(fps.max(1)), due_ns: None }
    }

    /// Whether the frame that arrived at `mono` is taken (a quarter period early counts).
    pub fn take(&mut self, mono: u64) -> bool {
        match self.due_ns {
            Some(due) if mono + self.gap_ns / 4 < due => false,
            // Fell more than a period behind (a pause): start again from this frame.
            Some(due) if mono > due + self.gap_ns => {
                self.due_ns = Some(mono + self.gap_ns);
                true
            }
            Some(due) => {
                self.due_ns = Some(due + self.gap_ns);
                true
            }
            None => {
                self.due_ns = Some(mono + self.gap_ns);
                true
            }
        }
    }
}

/// The largest frame taken from a camera (4K UHD): a bigger one is refused as garbage, so
/// that a camera cannot make the gateway decode and scale gigapixel images.
pub const MAX_PIXELS: u64 = 3840 * 2160;

/// Where a source's frames go in.
pub(crate) struct Intake<'a> {
    cam: &'a Camera,
    pacer: Pacer,
    bad: u32,
    last_frame: Instant,
}

impl<'a> Intake<'a> {
    pub fn new(cam: &'a Camera) -> Self {
        Self { cam, pacer: Pacer::new(cam.config.fps), bad: 0, last_frame: Instant::now() }
    }

    /// A frame as it arrived. Err: the source sends what is not JPEG, frame after frame.
    pub fn offer(&mut self, data: Bytes) -> Result<(), String> {
        let now = monotonic_ns();
        self.last_frame = Instant::now();
        // Thinned to the configured rate.
        if !self.pacer.take(now) {
            return Ok(());
        }
        let checked = jpeg::dimensions(&data).and_then(|(w, h)| match u64::from(w) * u64::from(h) > MAX_PIXELS {
            true => Err(jpeg::JpegError::Damaged(format!("a frame of {w}x{h}, over 3840x2160"))),
            false => Ok((w, h)),
        });
        match checked {
            Ok((w, h)) => {
                self.bad = 0;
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
        if !self.pacer.take(mono) {
            return Ok(());
        }
        if u64::from(width) * u64::from(height) > MAX_PIXELS {
            return Err(format!("the camera sends frames of {width}x{height}, over 3840x2160"));
        }
        // Decoded all the same (the next pictures depend on this one), encoded only for
        // someone; the camera stays live.
        if !self.cam.wanted() {
            self.cam.idle();
            self.cam.still_live(width, height);
            return Ok(());
        }
        let jpeg = jpeg::encode_rgb(rgb, width, height).map_err(|e| e.to_string())?;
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

#[cfg(test)]
mod tests {
    use super::Pacer;

    /// Frames a second `Pacer::new(want)` takes of a source at `have`, over 10 s.
    fn taken(have: u64, want: u32) -> usize {
        let mut p = Pacer::new(want);
        (0..have * 10).filter(|i| p.take(i * 1_000_000_000 / have)).count()
    }

    #[test]
    fn a_source_is_thinned_to_the_rate_asked_not_below_it() {
        assert_eq!(taken(15, 10), 100);
        assert_eq!(taken(25, 15), 150);
        assert_eq!(taken(30, 15), 150);
        assert_eq!(taken(15, 15), 150);
        assert_eq!(taken(10, 15), 100, "a slower source is taken whole");
    }

    #[test]
    fn a_cameras_secrets_are_never_shown() {
        let r = crate::config::camera::redacted("http://u:TopSecret@10.0.0.5/cam.mjpg?user=a&pwd=QueryS3cret");
        assert!(!r.contains("TopSecret") && !r.contains("QueryS3cret"), "{r}");
        assert!(r.contains("10.0.0.5"), "{r}");
        let e = crate::config::camera::CameraSource::parse("rtsp://").unwrap_err();
        assert!(e.contains("no host"), "{e}");
        let e = crate::config::camera::CameraSource::parse("http://u:TopSecret@127.0.0.1:99999/x").unwrap_err();
        assert!(!e.contains("TopSecret"), "{e}");
    }
}
