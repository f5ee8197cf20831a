//! A V4L2 camera on this machine (`camera = "/dev/videoN"`), read through Debian's ffmpeg:
//! ffmpeg negotiates the device's formats (YUYV, MJPEG, ...), captures at the configured
//! size and rate, and writes an MJPEG multipart stream to its stdout, which is parsed like
//! an IP camera's ([`super::mjpeg::Parser`]). A device that is unplugged ends ffmpeg; the
//! source then retries until it is back.

use std::path::Path;
use std::process::Stdio;

use tokio::io::AsyncReadExt;

use super::intake::{Intake, STALL};
use super::mjpeg::Parser;
use super::{Camera, CameraConfig};

/// The ffmpeg command line that reads `dev` as `cfg` says.
pub fn command(cfg: &CameraConfig, dev: &Path) -> Vec<String> {
    let mut v: Vec<String> = ["-nostdin", "-hide_banner", "-loglevel", "error", "-f", "v4l2", "-framerate"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.push(cfg.fps.to_string());
    v.push("-video_size".into());
    v.push(format!("{}x{}", cfg.width, cfg.height));
    v.push("-i".into());
    v.push(dev.display().to_string());
    v.extend(["-an", "-c:v", "mjpeg", "-q:v", "5", "-f", "mpjpeg", "-"].iter().map(|s| s.to_string()));
    v
}

/// Reads device `dev` until it fails; why it ended.
pub async fn run(cam: &Camera, dev: &Path) -> String {
    if !dev.exists() {
        return format!("{}: no such device (is the camera plugged in?)", dev.display());
    }
    let mut child = match tokio::process::Command::new("ffmpeg")
        .args(command(&cam.config, dev))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
    {
        Ok(c) => c,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return "ffmpeg is not installed: a V4L2 camera is read through it (apt-get install ffmpeg)".into()
        }
        Err(e) => return format!("cannot start ffmpeg: {e}"),
    };
    let (Some(mut out), Some(mut err)) = (child.stdout.take(), child.stderr.take()) else {
        return "ffmpeg gave no output".into();
    };
    // What ffmpeg says on stderr, its last 2 KiB, for the reason it stopped.
    let said = tokio::spawn(async move {
        let mut all = Vec::new();
        let mut buf = [0u8; 1024];
        while let Ok(n) = err.read(&mut buf).await {
            if n == 0 {
                break;
            }
            all.extend_from_slice(&buf[..n]);
            if all.len() > 2048 {
                all.drain(..all.len() - 2048);
            }
        }
        String::from_utf8_lossy(&all).trim().lines().last().unwrap_or("").to_string()
    });
    let mut parser = Parser::default();
    let mut intake = Intake::new(cam);
    let mut buf = vec![0u8; 64 * 1024];
    let why = loop {
        let n = match tokio::time::timeout(STALL, out.read(&mut buf)).await {
            Err(_) => break intake.stalled(),
            Ok(Ok(0)) => break String::new(),
            Ok(Ok(n)) => n,
            Ok(Err(e)) => break format!("reading ffmpeg's output: {e}"),
        };
        parser.push(&buf[..n]);
        let mut failed = None;
        loop {
            match parser.next_part() {
                Ok(Some(p)) => {
                    if let Err(w) = intake.offer(p) {
                        failed = Some(w);
                        break;
                    }
                }
                Ok(None) => break,
                Err(w) => {
                    failed = Some(w);
                    break;
                }
            }
        }
        if let Some(w) = failed {
            break w;
        }
    };
    let _ = child.kill().await;
    let last = said.await.unwrap_or_default();
    match (why.is_empty(), last.is_empty()) {
        (false, _) => why,
        (true, false) => format!("{}: {last}", dev.display()),
        (true, true) => format!("{}: ffmpeg stopped", dev.display()),
    }
}
