//! An RTSP camera with H.264: retina speaks RTSP (DESCRIBE, SETUP over interleaved TCP, PLAY)
//! and depacketises the video into access units (Annex B, parameter sets before each key
//! frame); openh264, built from its bundled source, decodes them on a thread of their own;
//! each picture is encoded to JPEG and published like any other source's frame. A frame is
//! stamped when its access unit arrives, before decoding.

use std::sync::Arc;

use retina::client::{Credentials, PlayOptions, Session, SessionOptions, SetupOptions};
use retina::codec::{CodecItem, FrameFormat};

use super::intake::{Intake, STALL};
use super::Camera;
use rt_core::rt::clock::monotonic_ns;

/// Access units that may wait for the decoder; more means it cannot keep up.
const QUEUE: usize = 16;
/// Access units in a row the decoder refuses before the stream is called garbage.
const BAD_LIMIT: u32 = 30;

/// Reads the camera at `url` until it fails; why it ended.
pub async fn run(cam: &Arc<Camera>, url: &str) -> String {
    let mut url = match reqwest::Url::parse(url) {
        Ok(u) => u,
        Err(e) => return format!("not a URL: {e}"),
    };
    let creds = (!url.username().is_empty()).then(|| Credentials {
        username: url.username().to_string(),
        password: url.password().unwrap_or("").to_string(),
    });
    let _ = url.set_username("");
    let _ = url.set_password(None);
    let opts = SessionOptions::default().creds(creds).user_agent(format!("rig-gateway {}", env!("CARGO_PKG_VERSION")));
    let mut session = match tokio::time::timeout(STALL, Session::describe(url, opts)).await {
        Err(_) => return format!("the camera did not answer within {} s", STALL.as_secs()),
        Ok(Err(e)) => return format!("RTSP DESCRIBE failed: {e}"),
        Ok(Ok(s)) => s,
    };
    let Some(i) =
        session.streams().iter().position(|s| s.media() == "video" && s.encoding_name().eq_ignore_ascii_case("h264"))
    else {
        return "the RTSP camera offers no H.264 video stream".into();
    };
    if let Err(e) = session.setup(i, SetupOptions::default().frame_format(FrameFormat::SIMPLE)).await {
        return format!("RTSP SETUP failed: {e}");
    }
    let playing = match session.play(PlayOptions::default()).await {
        Ok(p) => p,
        Err(e) => return format!("RTSP PLAY failed: {e}"),
    };
    let mut demuxed = match playing.demuxed() {
        Ok(d) => d,
        Err(e) => return format!("RTSP: {e}"),
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<(Vec<u8>, u64)>(QUEUE);
    let (done_tx, mut done_rx) = tokio::sync::oneshot::channel::<String>();
    let c = cam.clone();
    let decoder = std::thread::Builder::new().name(format!("h264-{}", cam.rig)).spawn(move || {
        let _ = done_tx.send(decode(&c, rx));
    });
    if let Err(e) = decoder {
        return format!("cannot start the H.264 decoder's thread: {e}");
    }
    let mut last = std::time::Instant::now();
    loop {
        let item = tokio::select! {
            why = &mut done_rx => return why.unwrap_or_else(|_| "the H.264 decoder stopped".into()),
            item = tokio::time::timeout(STALL, futures::StreamExt::next(&mut demuxed)) => item,
        };
        match item {
            Err(_) => return format!("no frame for {} s (the camera stalled)", STALL.as_secs()),
            Ok(None) => return "the camera closed the stream".into(),
            Ok(Some(Err(e))) => return format!("the RTSP stream broke: {e}"),
            Ok(Some(Ok(CodecItem::VideoFrame(f)))) => {
                last = std::time::Instant::now();
                let mono = monotonic_ns();
                match tx.try_send((f.into_data(), mono)) {
                    Ok(()) => {}
                    Err(std::sync::mpsc::TrySendError::Full(_)) => {
                        return "the H.264 decoder cannot keep up with the camera".into()
                    }
                    Err(std::sync::mpsc::TrySendError::Disconnected(_)) => {
                        return done_rx.await.unwrap_or_else(|_| "the H.264 decoder stopped".into())
                    }
                }
            }
            Ok(Some(Ok(_))) => {
                if last.elapsed() > STALL {
                    return format!("no frame for {} s (the camera stalled)", STALL.as_secs());
                }
            }
        }
    }
}

/// The decoder's thread: access units in, JPEG frames published; why it stopped.
fn decode(cam: &Camera, rx: std::sync::mpsc::Receiver<(Vec<u8>, u64)>) -> String {
    use openh264::formats::YUVSource;
    let mut decoder = match openh264::decoder::Decoder::new() {
        Ok(d) => d,
        Err(e) => return format!("cannot start the H.264 decoder: {e}"),
    };
    let mut intake = Intake::new(cam);
    let mut bad = 0u32;
    let mut rgb = Vec::new();
    while let Ok((au, mono)) = rx.recv() {
        match decoder.decode(&au) {
            Ok(Some(yuv)) => {
                bad = 0;
                let (w, h) = yuv.dimensions();
                rgb.resize(w * h * 3, 0);
                yuv.write_rgb8(&mut rgb);
                if let Err(why) = intake.offer_rgb(&rgb, w as u32, h as u32, mono) {
                    return why;
                }
            }
            Ok(None) => {}
            Err(e) => {
                cam.bad_frame();
                bad += 1;
                if bad >= BAD_LIMIT {
                    return format!("the camera's H.264 cannot be decoded ({e})");
                }
            }
        }
    }
    "the RTSP session ended".into()
}
