//! The camera path against real sources: the synthetic camera of a simulated rig, ffmpeg as
//! an MJPEG-over-HTTP camera (unplugged, back, sending garbage), GStreamer's RTSP server with
//! H.264, a V4L2 device that is not there; the lease and privacy rules on video; a run's
//! video read back from its MCAP by Foxglove's `mcap` reader, inside the run's span.

use std::collections::HashMap;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures::StreamExt;
use serde_json::{json, Value};
use server::{jpeg_dimensions, read_camera_stamp, MjpegParser};

use crate::common::*;

/// Reads `n` parts of an MJPEG stream: (headers, payload).
async fn parts(resp: reqwest::Response, n: usize) -> Vec<(String, Vec<u8>)> {
    let mut body = resp.bytes_stream();
    let mut p = MjpegParser::default();
    let mut out = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while out.len() < n {
        assert!(Instant::now() < deadline, "{} of {n} parts within 30 s", out.len());
        let chunk =
            tokio::time::timeout(Duration::from_secs(10), body.next()).await.expect("a chunk").expect("open").unwrap();
        p.push(&chunk);
        while let Some((h, b)) = p.next_with_headers().unwrap() {
            out.push((h, b.to_vec()));
        }
    }
    out.truncate(n);
    out
}

fn header<'a>(h: &'a str, name: &str) -> Option<&'a str> {
    h.lines().find_map(|l| l.trim().strip_prefix(&format!("{name}:")).map(str::trim))
}

async fn camera_state(c: &reqwest::Client, base: &str, rig: &str) -> Value {
    let (_, rigs) = get(c, &format!("{base}/api/v1/rigs")).await;
    rigs.as_array().unwrap().iter().find(|r| r["id"] == rig).unwrap()["camera"].clone()
}

async fn wait_state(c: &reqwest::Client, base: &str, rig: &str, state: &str) -> Value {
    poll(&format!("camera of {rig} {state}"), 30, || async {
        let cam = camera_state(c, base, rig).await;
        (cam["state"] == state).then_some(cam)
    })
    .await
}

fn metric(text: &str, name: &str, rig: &str) -> f64 {
    let key = format!("{name}{{rig=\"{rig}\"}} ");
    text.lines().find_map(|l| l.strip_prefix(&key)).and_then(|v| v.trim().parse().ok()).unwrap_or(-1.0)
}

/// ffmpeg's test pattern as an MJPEG-over-HTTP camera on `port` (`codec` "mjpeg", or "png"
/// for a camera that sends what is not JPEG).
fn ffmpeg_camera(port: u16, codec: &str) -> Child {
    Command::new("ffmpeg")
        .args([
            "-nostdin",
            "-hide_banner",
            "-loglevel",
            "error",
            "-re",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=640x480:rate=15",
        ])
        .args([
            "-c:v",
            codec,
            "-q:v",
            "5",
            "-f",
            "mpjpeg",
            "-content_type",
            "multipart/x-mixed-replace;boundary=ffmpeg",
        ])
        .args(["-listen", "1", &format!("http://127.0.0.1:{port}/cam.mjpg")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("ffmpeg (apt-get install ffmpeg; ./test.sh installs it)")
}

fn config(dir: &std::path::Path, text: &str) -> String {
    let f = dir.join("gw.toml");
    std::fs::write(&f, text).unwrap();
    f.display().to_string()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_synthetic_camera_shows_the_arm_and_a_run_keeps_its_video_for_foxglove() {
    let dir = temp_dir("camera-sim");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let u = |p: &str| format!("{}{p}", gw.url);
    let cam = wait_state(&c, &gw.url, "sim", "live").await;
    assert_eq!(
        (cam["source"].as_str(), cam["width"].as_u64(), cam["fps"].as_u64()),
        (Some("synthetic"), Some(640), Some(15))
    );

    // Three viewers that never read hold up nobody.
    let mut stalled = Vec::new();
    for _ in 0..3 {
        stalled.push(c.get(u("/api/v1/rigs/sim/camera")).send().await.unwrap());
    }
    // The stream: JPEG frames, each stamped with its number and time, read back from the image.
    let resp = c.get(u("/api/v1/rigs/sim/camera")).send().await.unwrap();
    assert_eq!(resp.status(), 200);
    assert!(resp.headers()["content-type"].to_str().unwrap().starts_with("multipart/x-mixed-replace"));
    let got = parts(resp, 6).await;
    let mut last: Option<(u64, u64)> = None;
    for (h, jpeg) in &got {
        assert_eq!(header(h, "x-camera-state"), Some("live"), "{h}");
        assert_eq!(jpeg_dimensions(jpeg).unwrap(), (640, 480));
        let seq: u64 = header(h, "x-frame-seq").unwrap().parse().unwrap();
        let (stamped, mono) = read_camera_stamp(jpeg).unwrap();
        assert_eq!(u64::from(stamped), seq & 0xFFFF_FFFF, "the frame's own stamp is its number");
        if let Some((s, m)) = last {
            assert!(seq > s && mono > m, "frames in order: {s} -> {seq}");
        }
        last = Some((seq, mono));
    }
    // Consecutive frames reached this viewer (at 15 a second, a few may be skipped, not more).
    let (first_seq, last_seq) = (header(&got[0].0, "x-frame-seq").unwrap(), header(&got[5].0, "x-frame-seq").unwrap());
    let gap = last_seq.parse::<u64>().unwrap() - first_seq.parse::<u64>().unwrap();
    assert!(gap <= 10, "6 frames spanned {gap} frame numbers beside 3 stalled viewers");
    drop(stalled);
    // A lower resolution and rate, as the viewer asks.
    let resp = c.get(u("/api/v1/rigs/sim/camera?scale=2&fps=2")).send().await.unwrap();
    let small = parts(resp, 3).await;
    let stamps: Vec<u64> = small.iter().map(|(_, j)| read_camera_stamp(j).unwrap().1).collect();
    for (_, j) in &small {
        assert_eq!(jpeg_dimensions(j).unwrap(), (320, 240));
    }
    for w in stamps.windows(2) {
        assert!(w[1] - w[0] >= 400_000_000, "at most 2 frames a second: {stamps:?}");
    }
    for (q, field) in
        [("fps=0", "fps"), ("fps=31", "fps"), ("scale=5", "scale"), ("scale=0", "scale"), ("colour=1", "colour")]
    {
        let (s, v) = get(&c, &u(&format!("/api/v1/rigs/sim/camera?{q}"))).await;
        assert!(s == 422 || s == 400, "{q}: {s} {v}");
        assert!(v.to_string().contains(field), "{q}: {v}");
    }
    let (s, v) = get(&c, &u("/api/v1/rigs/nope/camera")).await;
    assert_eq!(s, 404, "{v}");
    let (s, _) = get(&anonymous(), &u("/api/v1/rigs/sim/camera")).await;
    assert_eq!(s, 401);

    // The Foxglove session has the camera as a channel.
    let mut req = {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        format!("{}/api/v1/foxglove", gw.ws_base()).into_client_request().unwrap()
    };
    req.headers_mut().insert("authorization", format!("Bearer {}", gw.token).parse().unwrap());
    req.headers_mut().insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut fox, _) = tokio_tungstenite::connect_async(req).await.expect("foxglove connect");
    use futures::SinkExt;
    use tokio_tungstenite::tungstenite::Message;
    let channel = loop {
        let m = tokio::time::timeout(Duration::from_secs(10), fox.next()).await.unwrap().unwrap().unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                let ch = v["channels"].as_array().unwrap().iter().find(|c| c["topic"] == "/rigs/sim/camera").cloned();
                let ch = ch.expect("a camera channel");
                assert_eq!(ch["schemaName"], "foxglove.CompressedImage");
                break ch["id"].as_u64().unwrap();
            }
        }
    };
    let sub = json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel}]});
    fox.send(Message::Text(sub.to_string().into())).await.unwrap();
    let image = loop {
        let m = tokio::time::timeout(Duration::from_secs(10), fox.next()).await.unwrap().unwrap().unwrap();
        if let Message::Binary(b) = m {
            let (sub, _ts, payload) = server::parse_message_data(&b).unwrap();
            assert_eq!(sub, 7);
            break serde_json::from_slice::<Value>(payload).unwrap();
        }
    };
    assert_eq!(image["format"], "jpeg");
    assert!(image["data"].as_str().unwrap().starts_with("/9j/"), "base64 of a JPEG");
    drop(fox);

    // A realtime run keeps the frames of its span, on the samples' time base.
    let req = json!({"rig": "sim", "pacing": "realtime", "duration_s": 3.0});
    let id = submit(&c, &gw.url, &req).await;
    let done = wait_done(&c, &gw.url, id).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let (s, video) = get(&c, &u(&format!("/api/v1/experiments/{id}/video"))).await;
    assert_eq!(s, 200, "{video}");
    let frames = video["frames"].as_array().unwrap();
    // 10 frames a second are kept ([storage] camera_record_fps), over 3 s.
    assert!((20..=31).contains(&frames.len()), "{} frames", frames.len());
    let ts: Vec<f64> = frames.iter().map(|f| f["t"].as_f64().unwrap()).collect();
    assert!(ts[0] >= 0.0 && ts[0] < 0.2 && *ts.last().unwrap() <= 3.0, "{ts:?}");
    assert!(ts.windows(2).all(|w| w[1] > w[0]), "{ts:?}");
    let f0 = c.get(u(&format!("/api/v1/experiments/{id}/video/0"))).send().await.unwrap();
    assert_eq!(f0.headers()["content-type"], "image/jpeg");
    let jpeg = f0.bytes().await.unwrap();
    assert_eq!(jpeg_dimensions(&jpeg).unwrap(), (640, 480));
    let (s, v) = get(&c, &u(&format!("/api/v1/experiments/{id}/video/999"))).await;
    assert_eq!(s, 404, "{v}");
    let (s, v) = get(&c, &u(&format!("/api/v1/experiments/{id}/video/x"))).await;
    assert!(s == 422 || s == 400, "{v}");

    // Its MCAP, read by Foxglove's reader: the image channel, inside the samples' span.
    let mcap =
        c.get(u(&format!("/api/v1/experiments/{id}/samples?format=mcap"))).send().await.unwrap().bytes().await.unwrap();
    let file = dir.join("run.mcap");
    std::fs::write(&file, &mcap).unwrap();
    let script = r#"
import sys, json, base64
from mcap.reader import make_reader
spans = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    for schema, channel, m in r.iter_messages():
        s = spans.setdefault(channel.topic, {"schema": schema.name, "n": 0, "first": m.log_time, "last": m.log_time})
        s["n"] += 1; s["first"] = min(s["first"], m.log_time); s["last"] = max(s["last"], m.log_time)
        if schema.name == "foxglove.CompressedImage" and s["n"] == 1:
            d = json.loads(m.data)
            s["jpeg"] = base64.b64decode(d["data"])[:2].hex()
            s["stamp"] = d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"] == m.log_time
print(json.dumps(spans))
"#;
    let out = Command::new(venv_python()).args(["-c", script]).arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let spans: Value = serde_json::from_slice(&out.stdout).unwrap();
    let samples = &spans[format!("/experiments/{id}/samples")];
    let camera = &spans[format!("/experiments/{id}/camera")];
    assert_eq!(camera["schema"], "foxglove.CompressedImage", "{spans}");
    assert_eq!(camera["n"].as_u64(), Some(frames.len() as u64));
    assert_eq!((camera["jpeg"].as_str(), camera["stamp"].as_bool()), (Some("ffd8"), Some(true)), "{camera}");
    let (s0, s1) = (samples["first"].as_u64().unwrap(), samples["last"].as_u64().unwrap());
    let (c0, c1) = (camera["first"].as_u64().unwrap(), camera["last"].as_u64().unwrap());
    assert!(s0 <= c0 && c1 <= s1, "video {c0}..{c1} inside the samples' {s0}..{s1}");

    let m = c.get(u("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(metric(&m, "rig_gateway_camera_frames_total", "sim") > 0.0);
    assert_eq!(metric(&m, "rig_gateway_camera_live", "sim"), 1.0);
    assert!(metric(&m, "rig_gateway_camera_recorded_frames_total", "sim") >= frames.len() as f64);
    // Removing the record removes its video.
    let d = c.delete(u(&format!("/api/v1/experiments/{id}"))).send().await.unwrap();
    assert!(d.status().is_success());
    let db = dir.join("gateway.sqlite");
    let n = Command::new("python3")
        .args(["-c", "import sqlite3,sys; print(sqlite3.connect(sys.argv[1]).execute('SELECT COUNT(*) FROM camera_frames').fetchone()[0])"])
        .arg(&db)
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&n.stdout).trim(), "0");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_mjpeg_camera_is_lost_when_unplugged_or_sending_garbage_and_back_when_it_returns() {
    let dir = temp_dir("camera-mjpeg");
    let port = free_port();
    let cfg = config(
        &dir,
        &format!(
            "[storage]\ncamera_mb_per_run = 1\ncamera_record_fps = 30\n\
             [[rigs]]\nid = \"arm\"\ncamera = \"http://127.0.0.1:{port}/cam.mjpg\"\n\
             [[rigs]]\nid = \"usb\"\ncamera = \"/dev/video-rig-gateway-test\"\n"
        ),
    );
    let mut ffmpeg = ffmpeg_camera(port, "mjpeg");
    let gw = Gateway::start_with(&dir, &["--config", &cfg]);
    let c = gw.client();
    let u = |p: &str| format!("{}{p}", gw.url);
    // ffmpeg may start listening after the gateway's first try: the camera comes up.
    wait_state(&c, &gw.url, "arm", "live").await;
    let f = c.get(u("/api/v1/rigs/arm/camera/frame")).send().await.unwrap();
    assert_eq!(f.status(), 200);
    assert_eq!(jpeg_dimensions(&f.bytes().await.unwrap()).unwrap(), (640, 480));
    let resp = c.get(u("/api/v1/rigs/arm/camera?scale=4")).send().await.unwrap();
    let got = parts(resp, 2).await;
    assert_eq!(jpeg_dimensions(&got[1].1).unwrap(), (160, 120));

    // A run keeps at most its budget of video (1 MB here: ~55 of ffmpeg's frames of 18 KB,
    // where 5 s at 15 frames a second are 75).
    let id = submit(&c, &gw.url, &json!({"rig": "arm", "pacing": "realtime", "duration_s": 5.0})).await;
    assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");
    let (_, video) = get(&c, &u(&format!("/api/v1/experiments/{id}/video"))).await;
    let (n, bytes) = (video["frames"].as_array().unwrap().len(), video["bytes"].as_u64().unwrap());
    assert!(bytes <= 1_000_000 && n >= 20, "{n} frames, {bytes} bytes");
    let m = c.get(u("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(
        metric(&m, "rig_gateway_camera_unrecorded_frames_total", "arm") > 0.0,
        "frames over the budget are counted"
    );

    // Unplugged: lost, saying since when and why; the plots' side is untouched.
    ffmpeg.kill().unwrap();
    ffmpeg.wait().unwrap();
    let cam = wait_state(&c, &gw.url, "arm", "lost").await;
    assert!(cam["detail"].as_str().is_some_and(|d| !d.is_empty()) && cam["since"].is_string(), "{cam}");
    let (s, v) = get(&c, &u("/api/v1/rigs/arm/camera/frame")).await;
    assert_eq!(s, 503, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("lost"), "{v}");
    let (s, health) = get(&c, &u("/api/v1/health")).await;
    assert_eq!(s, 200, "a lost camera is no reason to take the rig out: {health}");
    // An open stream is shown the card, not a frozen frame.
    let resp = c.get(u("/api/v1/rigs/arm/camera")).send().await.unwrap();
    let card = parts(resp, 1).await;
    assert_eq!(header(&card[0].0, "x-camera-state"), Some("lost"));

    // Back: live again.
    let mut ffmpeg = ffmpeg_camera(port, "mjpeg");
    wait_state(&c, &gw.url, "arm", "live").await;
    ffmpeg.kill().unwrap();
    ffmpeg.wait().unwrap();
    // Garbage: PNG frames where JPEG should be.
    let mut ffmpeg = ffmpeg_camera(port, "png");
    let cam = poll("the camera called garbage", 60, || async {
        let cam = camera_state(&c, &gw.url, "arm").await;
        (cam["state"] == "lost" && cam["detail"].as_str().is_some_and(|d| d.contains("not a JPEG"))).then_some(cam)
    })
    .await;
    ffmpeg.kill().unwrap();
    ffmpeg.wait().unwrap();
    let m = c.get(u("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(metric(&m, "rig_gateway_camera_bad_frames_total", "arm") >= 10.0, "{cam}");
    assert!(metric(&m, "rig_gateway_camera_lost_total", "arm") >= 2.0);

    // A V4L2 device that is not plugged in.
    let usb = wait_state(&c, &gw.url, "usb", "lost").await;
    assert!(usb["detail"].as_str().unwrap().contains("no such device"), "{usb}");
    assert_eq!(usb["source"], "v4l2");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_rtsp_camera_with_h264_is_decoded_and_shown() {
    let dir = temp_dir("camera-rtsp");
    let mut server = Command::new("/usr/bin/python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/camera/rtsp_server.py"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("GStreamer's RTSP server (./test.sh installs python3-gi and gst-rtsp-server)");
    let port = {
        use std::io::BufRead;
        let mut line = String::new();
        std::io::BufReader::new(server.stdout.take().unwrap()).read_line(&mut line).unwrap();
        line.trim().parse::<u16>().expect("the RTSP server's port")
    };
    let cfg = config(&dir, &format!("[[rigs]]\nid = \"arm\"\ncamera = \"rtsp://127.0.0.1:{port}/cam\"\n"));
    let gw = Gateway::start_with(&dir, &["--config", &cfg]);
    let c = gw.client();
    let cam = wait_state(&c, &gw.url, "arm", "live").await;
    assert_eq!(
        (cam["source"].as_str(), cam["width"].as_u64(), cam["height"].as_u64()),
        (Some("rtsp"), Some(640), Some(480))
    );
    let resp = c.get(format!("{}/api/v1/rigs/arm/camera", gw.url)).send().await.unwrap();
    let got = parts(resp, 5).await;
    let seqs: Vec<u64> = got.iter().map(|(h, _)| header(h, "x-frame-seq").unwrap().parse().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    for (_, j) in &got {
        assert_eq!(jpeg_dimensions(j).unwrap(), (640, 480));
    }
    server.kill().unwrap();
    server.wait().unwrap();
    let cam = wait_state(&c, &gw.url, "arm", "lost").await;
    assert!(!cam["detail"].as_str().unwrap().is_empty());
}

#[tokio::test(flavor = "multi_thread")]
async fn during_a_slot_only_its_holder_and_staff_see_the_camera_and_a_private_run_is_hidden() {
    let dir = temp_dir("camera-lease");
    let gw = Gateway::start(&dir);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    user_add(&dir, "iris", "instructor");
    let u = |p: &str| format!("{}{p}", gw.url);
    let (ada, bob, iris) = (
        client_with(&token_for(&dir, "ada")),
        client_with(&token_for(&dir, "bob")),
        client_with(&token_for(&dir, "iris")),
    );
    wait_state(&iris, &gw.url, "sim", "live").await;

    // Walk-up: ada runs; bob's open stream shows the "private run" card, not her arm.
    let bob_stream = bob.get(u("/api/v1/rigs/sim/camera?fps=5")).send().await.unwrap();
    assert_eq!(bob_stream.status(), 200);
    let id = submit(&ada, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 4.0})).await;
    let mut states = HashMap::new();
    let mut body = bob_stream.bytes_stream();
    let mut p = MjpegParser::default();
    let deadline = Instant::now() + Duration::from_secs(30);
    while !states.contains_key("private") {
        assert!(Instant::now() < deadline, "bob is shown the private card: {states:?}");
        let chunk = tokio::time::timeout(Duration::from_secs(10), body.next()).await.unwrap().unwrap().unwrap();
        p.push(&chunk);
        while let Some((h, _)) = p.next_with_headers().unwrap() {
            *states.entry(header(&h, "x-camera-state").unwrap_or("").to_string()).or_insert(0) += 1;
        }
    }
    // The owner and staff see the run's frames.
    for who in [&ada, &iris] {
        let r = who.get(u("/api/v1/rigs/sim/camera/frame")).send().await.unwrap();
        if r.status() == 200 {
            continue;
        }
        // The run may have ended between: then the idle arm is public again.
        let e = get(&iris, &u(&format!("/api/v1/experiments/{id}"))).await.1;
        assert_ne!(e["status"], "running", "owner/staff refused during the run: {}", r.status());
    }
    let (s, v) = get(&bob, &u("/api/v1/rigs/sim/camera/frame")).await;
    let e = get(&iris, &u(&format!("/api/v1/experiments/{id}"))).await.1;
    if e["status"] == "running" {
        assert_eq!(s, 403, "{v}");
        assert!(v["detail"].as_str().unwrap().contains("private"), "{v}");
    }
    wait_done(&ada, &gw.url, id).await;
    // Bob may not read ada's video either.
    let (s, _) = get(&bob, &u(&format!("/api/v1/experiments/{id}/video"))).await;
    assert_eq!(s, 403);

    // A slot of ada's: bob is refused the camera, naming why; ada and staff see it.
    let (s, b) =
        post(&ada, &u("/api/v1/bookings"), &json!({"rig": "sim", "start": at(1500), "end": at(600_000)})).await;
    assert_eq!(s, 201, "{b}");
    let v = poll("the slot holds", 20, || async {
        let (s, v) = get(&bob, &u("/api/v1/rigs/sim/camera/frame")).await;
        (s == 403 && v["detail"].as_str().is_some_and(|d| d.contains("booked"))).then_some(v)
    })
    .await;
    assert!(v["detail"].as_str().unwrap().contains("booked by another user"), "{v}");
    // The stream too, at once, with the reason (not a 200 that never shows anything).
    let r = bob.get(u("/api/v1/rigs/sim/camera")).send().await.unwrap();
    assert_eq!(r.status(), 403);
    let v: Value = r.json().await.unwrap();
    assert!(v["detail"].as_str().unwrap().contains("during a slot only its holder"), "{v}");
    for who in [&ada, &iris] {
        let r = who.get(u("/api/v1/rigs/sim/camera/frame")).send().await.unwrap();
        assert_eq!(r.status(), 200);
    }
}

fn at(offset_ms: i64) -> String {
    (jiff::Timestamp::now() + jiff::SignedDuration::from_millis(offset_ms)).to_string()
}

/// Whether a synthetic 640x480 frame shows the arm at rest: the link's tip (a blue disc) is
/// straight up from the hub (see `live::camera::synthetic::render`), where a moved arm leaves
/// the background.
fn at_rest(jpeg: &[u8]) -> bool {
    let (rgb, w, _) = server::jpeg_rgb(jpeg).unwrap();
    let i = ((104 * w + 320) * 3) as usize;
    let (r, b) = (rgb[i], rgb[i + 2]);
    b > 110 && r < 110
}

#[tokio::test(flavor = "multi_thread")]
async fn no_frame_of_another_users_run_reaches_a_viewer_not_even_its_last() {
    let dir = temp_dir("camera-run-end");
    let gw = Gateway::start(&dir);
    let u = |p: &str| format!("{}{p}", gw.url);
    user_add(&dir, "ada", "student");
    user_add(&dir, "bob", "student");
    let (ada, bob) = (client_with(&token_for(&dir, "ada")), client_with(&token_for(&dir, "bob")));
    wait_state(&bob, &gw.url, "sim", "live").await;
    let first = bob.get(u("/api/v1/rigs/sim/camera/frame")).send().await.unwrap().bytes().await.unwrap();
    assert!(at_rest(&first), "the idle arm is drawn at rest");
    // Bob watches every frame while ada moves the arm to 0.5 rad three times; each run ends
    // with the simulated arm put back at rest. A frame bob is shown live is never one of hers.
    let stream = bob.get(u("/api/v1/rigs/sim/camera")).send().await.unwrap();
    let seen = std::sync::Arc::new(std::sync::Mutex::new((0u32, 0u32, 0u32)));
    let counts = seen.clone();
    let watcher = tokio::spawn(async move {
        let mut body = stream.bytes_stream();
        let mut p = MjpegParser::default();
        while let Ok(Some(Ok(chunk))) = tokio::time::timeout(Duration::from_secs(5), body.next()).await {
            p.push(&chunk);
            while let Some((h, jpeg)) = p.next_with_headers().unwrap() {
                let mut c = counts.lock().unwrap();
                match header(&h, "x-camera-state") {
                    Some("live") => {
                        c.0 += 1;
                        if !at_rest(&jpeg) {
                            c.2 += 1;
                        }
                    }
                    Some("private") => c.1 += 1,
                    _ => {}
                }
            }
        }
    });
    let staff = gw.client();
    for k in 0..3 {
        let id = submit(&ada, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 2.0})).await;
        if k == 0 {
            // The check can tell: staff, who may see the run, are shown the arm moved.
            poll("staff see the arm move", 20, || async {
                let r = staff.get(u("/api/v1/rigs/sim/camera/frame")).send().await.unwrap();
                let ok = r.status() == 200;
                let jpeg = r.bytes().await.unwrap();
                (ok && !at_rest(&jpeg)).then_some(())
            })
            .await;
        }
        assert_eq!(wait_done(&ada, &gw.url, id).await["status"], "succeeded");
        // Bob is shown the idle arm again before the next run.
        let before = seen.lock().unwrap().0;
        poll("bob sees the idle arm again", 20, || async { (seen.lock().unwrap().0 > before + 3).then_some(()) }).await;
    }
    watcher.abort();
    let (live, private, moved) = *seen.lock().unwrap();
    assert!(private >= 3 && live >= 9, "{live} live frames, {private} private cards");
    assert_eq!(moved, 0, "{moved} of {live} live frames showed ada's arm away from rest");
}
