//! One viewer of a rig's camera: an MJPEG stream (multipart/x-mixed-replace, one JPEG a
//! part), what an `<img>` shows and any MJPEG client reads.
//!
//! The viewer's task waits until its connection has taken the previous part, then sends the
//! newest frame of its resolution, at most `fps` a second: a slow viewer skips frames and
//! holds up nobody. Instead of a frame it is shown a card, once, when the frame is not for
//! it: another user's run (the same rule as the live samples), the slot of another user
//! (the `gate`, checked every second), or a camera that is lost or not yet live. Its
//! credential is watched like a WebSocket's (`live::guard`): revoked, the stream ends.

use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use axum::body::{Body, Bytes};
use tokio::time::Instant;

use super::super::guard::Guard;
use super::super::hub::{sees, Viewer};
use super::{synthetic, CamFrame, Camera, Health};

/// The multipart boundary of the gateway's MJPEG streams.
pub const BOUNDARY: &str = "rig-gateway-frame";
/// How often the gate (the lease) is asked again.
const GATE_EVERY: Duration = Duration::from_secs(1);

/// The media type of the stream.
pub fn content_type() -> String {
    format!("multipart/x-mixed-replace; boundary={BOUNDARY}")
}

/// What a viewer asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewOptions {
    /// At most this many frames a second.
    pub fps: u32,
    /// 1/`scale` of the camera's width and height (in [`super::SCALES`]).
    pub scale: u32,
}

/// Why the viewer may not see the rig now (None: it may), asked every second.
pub type Gate = Arc<dyn Fn() -> Option<String> + Send + Sync>;

/// What a viewer is shown.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Show {
    Frame(u64),
    /// The rig is booked by someone else.
    Withheld(String),
    /// Another user's run.
    Private,
    Lost(String),
    Waiting,
}

impl Show {
    pub fn word(&self) -> &'static str {
        match self {
            Self::Frame(_) => "live",
            Self::Withheld(_) => "booked",
            Self::Private => "private",
            Self::Lost(_) => "lost",
            Self::Waiting => "connecting",
        }
    }
}

/// What `viewer` is to be shown of `f`.
pub fn decide(cam: &Camera, viewer: &Viewer, f: Option<&CamFrame>, withheld: Option<&str>) -> Show {
    if let Some(w) = withheld {
        return Show::Withheld(w.to_string());
    }
    match f {
        Some(f) if !sees(viewer, f.audience.as_deref()) => Show::Private,
        Some(f) => Show::Frame(f.seq),
        None => {
            let st = cam.status();
            match st.health {
                Health::Lost => {
                    let since = crate::time::rfc3339(st.since_ms);
                    let hms = since.get(11..19).unwrap_or(&since);
                    Show::Lost(format!("since {hms} UTC: {}", st.detail))
                }
                _ => Show::Waiting,
            }
        }
    }
}

/// The card shown instead of a frame, at the camera's size over `scale`.
pub fn card(cam: &Camera, show: &Show, scale: u32) -> Option<Bytes> {
    let st = cam.status();
    let (w, h) = match (st.width, st.height) {
        (0, _) | (_, 0) => (cam.config.width, cam.config.height),
        size => size,
    };
    let (w, h) = ((w / scale.max(1)).max(160), (h / scale.max(1)).max(120));
    let (title, detail, tint) = match show {
        Show::Frame(_) => return None,
        Show::Withheld(why) => ("BOOKED", why.as_str(), [70, 70, 110]),
        Show::Private => {
            ("PRIVATE RUN", "another user's experiment is running; its video is private until it ends", [60, 60, 80])
        }
        Show::Lost(why) => ("CAMERA LOST", why.as_str(), [120, 40, 40]),
        Show::Waiting => ("CONNECTING", "waiting for the camera's first frame", [70, 70, 70]),
    };
    synthetic::card(w, h, title, detail, tint).ok()
}

/// One part of the stream.
pub fn part(jpeg: &[u8], seq: Option<u64>, unix_ns: u64, state: &str) -> Bytes {
    let mut v = Vec::with_capacity(jpeg.len() + 200);
    v.extend_from_slice(
        format!("--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n", jpeg.len()).as_bytes(),
    );
    if let Some(s) = seq {
        v.extend_from_slice(format!("X-Frame-Seq: {s}\r\nX-Frame-Timestamp: {unix_ns}\r\n").as_bytes());
    }
    v.extend_from_slice(format!("X-Camera-State: {state}\r\n\r\n").as_bytes());
    v.extend_from_slice(jpeg);
    v.extend_from_slice(b"\r\n");
    Bytes::from(v)
}

/// Counts a viewer while it lives.
struct Counted(Arc<Camera>);

impl Drop for Counted {
    fn drop(&mut self) {
        self.0.counters.viewers.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The MJPEG body of `viewer`'s stream.
pub fn body(cam: Arc<Camera>, viewer: Viewer, opts: ViewOptions, gate: Gate, guard: Guard) -> Body {
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, Infallible>>(1);
    tokio::spawn(stream(cam, viewer, opts, gate, guard, tx));
    Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
}

async fn stream(
    cam: Arc<Camera>,
    viewer: Viewer,
    opts: ViewOptions,
    gate: Gate,
    mut guard: Guard,
    tx: tokio::sync::mpsc::Sender<Result<Bytes, Infallible>>,
) {
    cam.counters.viewers.fetch_add(1, Ordering::Relaxed);
    let _counted = Counted(cam.clone());
    let mut frames = cam.subscribe(opts.scale);
    let mut closing = cam.live.closing.subscribe();
    let gap = Duration::from_nanos(1_000_000_000 / u64::from(opts.fps.max(1)));
    let mut shown: Option<Show> = None;
    let mut next_at = Instant::now();
    let mut withheld = gate();
    let mut gate_at = Instant::now();
    'session: loop {
        // The connection took the last part: there is room for the next. A viewer that takes
        // nothing for 30 s is gone (as on the WebSockets).
        let permit = tokio::select! {
            p = tokio::time::timeout(Duration::from_secs(30), tx.reserve()) => match p { Ok(Ok(p)) => p, _ => break },
            Ok(()) = guard.revoked.changed() => break,
            _ = closing.changed() => break,
        };
        tokio::select! {
            _ = tokio::time::sleep_until(next_at) => {}
            Ok(()) = guard.revoked.changed() => break,
            _ = closing.changed() => break,
        }
        // Something new to show: a new frame, or a change of what the viewer may see.
        let (show, frame) = loop {
            if gate_at.elapsed() >= GATE_EVERY {
                withheld = gate();
                gate_at = Instant::now();
            }
            let f = frames.borrow_and_update().clone();
            let show = decide(&cam, &viewer, f.as_deref(), withheld.as_deref());
            // A live camera that has no frame yet for this resolution is a frame away: no card.
            let coming = show == Show::Waiting && cam.status().health == Health::Live;
            if shown.as_ref() != Some(&show) && !coming {
                break (show, f);
            }
            tokio::select! {
                r = frames.changed() => if r.is_err() { break 'session },
                _ = tokio::time::sleep(GATE_EVERY) => {}
                Ok(()) = guard.revoked.changed() => break 'session,
                _ = closing.changed() => break 'session,
                _ = tx.closed() => break 'session,
            }
        };
        let bytes = match (&show, &frame) {
            (Show::Frame(_), Some(f)) => part(&f.jpeg, Some(f.seq), cam.live.unix_ns(f.mono_ns), show.word()),
            _ => {
                let c = cam.clone();
                let s = show.clone();
                let scale = opts.scale;
                match tokio::task::spawn_blocking(move || card(&c, &s, scale)).await {
                    Ok(Some(jpeg)) => part(&jpeg, None, 0, show.word()),
                    _ => break,
                }
            }
        };
        cam.counters.frames_sent.fetch_add(1, Ordering::Relaxed);
        cam.counters.bytes_sent.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        permit.send(Ok(bytes));
        shown = Some(show);
        next_at = Instant::now() + gap;
    }
}
