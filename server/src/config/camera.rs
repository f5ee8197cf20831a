//! `[[rigs]] camera = ...`: where a rig's video comes from, parsed once with the rest of the
//! config (the camera itself is `live::camera`).

/// Where a rig's video comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraSource {
    /// The simulated arm, drawn from the loop's samples.
    Synthetic,
    /// `http://...`: multipart/x-mixed-replace JPEG, what most IP cameras serve.
    Mjpeg(String),
    /// `rtsp://...`: H.264 over RTSP (interleaved TCP).
    Rtsp(String),
    /// `/dev/videoN`: a V4L2 device, read by ffmpeg.
    V4l2(std::path::PathBuf),
}

impl CameraSource {
    /// `camera = "..."` of a `[[rigs]]` entry; None for "none".
    pub fn parse(s: &str) -> Result<Option<Self>, String> {
        let lower = s.to_ascii_lowercase();
        Ok(Some(match s {
            "none" => return Ok(None),
            "synthetic" => Self::Synthetic,
            _ if lower.starts_with("https://") => {
                return Err("camera: an MJPEG camera over https is not supported; give its http:// address on the \
                     lab's network"
                    .into())
            }
            _ if lower.starts_with("http://") => {
                url_with_host(s)?;
                Self::Mjpeg(s.into())
            }
            _ if lower.starts_with("rtsp://") => {
                url_with_host(s)?;
                Self::Rtsp(s.into())
            }
            _ if s.starts_with("/dev/") => Self::V4l2(s.into()),
            _ => {
                return Err(format!(
                    "camera: must be \"none\", \"synthetic\", an MJPEG camera's http:// URL, an RTSP camera's \
                     rtsp:// URL, or a V4L2 device /dev/videoN, got {:?}",
                    redacted(s)
                ))
            }
        }))
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Self::Synthetic => "synthetic",
            Self::Mjpeg(_) => "mjpeg",
            Self::Rtsp(_) => "rtsp",
            Self::V4l2(_) => "v4l2",
        }
    }
}

/// `url` without the password it may hold (for logs, messages and the rig's view).
/// `url` without the secrets it may hold (its password, its query, where many IP cameras
/// take theirs), for logs and messages.
pub fn redacted(url: &str) -> String {
    match reqwest::Url::parse(url) {
        Ok(mut u) => {
            if u.password().is_some() {
                let _ = u.set_password(Some("***"));
            }
            if u.query().is_some() {
                u.set_query(Some("***"));
            }
            u.to_string()
        }
        Err(_) => "(not a URL)".to_string(),
    }
}

/// Checks that a camera's URL parses and names a host (its secrets never in the message).
fn url_with_host(s: &str) -> Result<(), String> {
    let u = reqwest::Url::parse(s).map_err(|e| format!("camera: not a URL ({e}): {:?}", redacted(s)))?;
    if u.host_str().is_none_or(str::is_empty) {
        return Err(format!("camera: the URL names no host: {:?}", redacted(s)));
    }
    Ok(())
}

/// A rig's camera, from the config.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraConfig {
    pub source: CameraSource,
    /// Frames a second the gateway takes (a faster source is thinned; the synthetic camera
    /// draws this many).
    pub fps: u32,
    /// The synthetic camera's and a V4L2 device's frame size.
    pub width: u32,
    pub height: u32,
}

/// How a rig's realtime runs are recorded (`[storage] camera_record_fps`, `camera_mb_per_run`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordPolicy {
    /// Frames a second kept at most.
    pub fps: u32,
    /// Bytes of video a run may keep.
    pub budget_bytes: u64,
}

impl Default for RecordPolicy {
    fn default() -> Self {
        Self { fps: 10, budget_bytes: 64_000_000 }
    }
}
