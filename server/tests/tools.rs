//! The tools users already have, against the real binary: the Foxglove WebSocket protocol
//! (an independent Python client written from the spec, and Rust clients for the
//! back-pressure and privacy rules), MCAP read back by the `mcap` package from PyPI, and the
//! repository's Python client package (its unittest suite, mypy --strict, and the Fig. 7-8
//! example), and the READMEs' command blocks as a reader runs them.

use std::time::{Duration, Instant};

use crate::common::*;
use futures::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn repo(path: &str) -> String {
    format!("{}/../{path}", env!("CARGO_MANIFEST_DIR"))
}

/// Runs the venv's Python with `args` and `env` (in `cwd`): whether it succeeded, and its
/// stdout and stderr.
fn python(args: &[&str], env: &[(&str, &str)], cwd: Option<&str>) -> (bool, String) {
    let mut cmd = std::process::Command::new(venv_python());
    cmd.args(args);
    for (k, v) in env {
        cmd.env(k, v);
    }
    if let Some(d) = cwd {
        cmd.current_dir(d);
    }
    let out = cmd.output().expect("run python");
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

fn last_json(text: &str) -> Value {
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<Value>(l).ok().filter(|v| v.is_object()))
        .unwrap_or(json!({}))
}

#[test]
fn an_independent_foxglove_client_gets_every_sample_with_either_subprotocol() {
    let dir = temp_dir("foxglove-py");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let script = repo("tests/python/foxglove_client.py");
    for extra in
        [&["--subprotocol", "foxglove.sdk.v1"][..], &["--subprotocol", "foxglove.websocket.v1", "--query-token"]]
    {
        let mut args = vec![script.as_str(), "--url", &gw.url, "--duration", "1"];
        args.extend_from_slice(extra);
        let (ok, out) = python(&args, &[("RIG_GATEWAY_TOKEN", &gw.token)], None);
        let v = last_json(&out);
        assert!(ok && v["ok"] == true, "{extra:?}: {out}");
        assert_eq!(v["samples"], 500);
        assert_eq!(v["subprotocol"], extra[1]);
    }
    gw.stop();
}

#[test]
fn mcap_exports_read_back_with_the_mcap_package() {
    let dir = temp_dir("mcap-py");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let (ok, out) =
        python(&[&repo("tests/python/mcap_check.py"), "--url", &gw.url], &[("RIG_GATEWAY_TOKEN", &gw.token)], None);
    let v = last_json(&out);
    assert!(ok && v["ok"] == true, "{out}");
    assert_eq!(v["session_messages"], 500);
    gw.stop();
}

#[test]
fn the_python_client_package_against_the_real_binary() {
    let dir = temp_dir("py-client");
    user_add(&dir, "admin", "admin");
    let password = user_add(&dir, "sam", "student");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let env = [
        ("RIG_GATEWAY_URL", gw.url.as_str()),
        ("RIG_GATEWAY_TOKEN", gw.token.as_str()),
        ("RIG_GATEWAY_TEST_STUDENT", "sam"),
        ("RIG_GATEWAY_TEST_PASSWORD", password.as_str()),
    ];
    let tests = repo("clients/python/tests");
    let (ok, out) = python(&["-m", "unittest", "discover", "-v", "-s", &tests], &env, None);
    assert!(ok, "{out}");
    assert!(out.contains("Ran 6 tests") && !out.contains("skipped"), "every test ran: {out}");

    let figs = dir.join("figs");
    let (ok, out) = python(
        &[&repo("clients/python/examples/fig7_8.py"), "--out", figs.to_str().unwrap()],
        &env,
        Some(&repo("clients/python")),
    );
    let v = last_json(&out);
    assert!(ok && v["ok"] == true, "{out}");
    for name in ["fig7_joint_angle.png", "fig8_coupling_torque.png"] {
        let png = std::fs::read(figs.join(name)).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{name}");
    }
    gw.stop();

    let (ok, out) = python(&["-m", "mypy", "src", "examples", "tests"], &[], Some(&repo("clients/python")));
    assert!(ok && out.contains("Success"), "mypy --strict (pyproject.toml): {out}");
}

/// A Foxglove client (tokio-tungstenite), subscribed to `channels` of rig `sim` as
/// subscription ids 100, 101, ...; `recv_buf`: a small kernel receive buffer, so that not
/// reading stalls it quickly.
async fn foxglove(gw: &Gateway, token: &str, topics: &[&str], recv_buf: Option<u32>) -> (Ws, Vec<u32>) {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = (gw.url.replace("http://", "ws://") + "/api/v1/foxglove").into_client_request().unwrap();
    req.headers_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
    req.headers_mut().insert("sec-websocket-protocol", "foxglove.websocket.v1".parse().unwrap());
    let addr: std::net::SocketAddr = gw.url.trim_start_matches("http://").parse().unwrap();
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    if let Some(b) = recv_buf {
        sock.set_recv_buffer_size(b).unwrap();
    }
    let stream = sock.connect(addr).await.unwrap();
    let (mut ws, resp) =
        tokio_tungstenite::client_async(req, tokio_tungstenite::MaybeTlsStream::Plain(stream)).await.unwrap();
    assert_eq!(resp.headers()["sec-websocket-protocol"], "foxglove.websocket.v1");
    let mut channels = Vec::new();
    while channels.is_empty() {
        if let Some(Ok(Message::Text(t))) = ws.next().await {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                for topic in topics {
                    let c = v["channels"].as_array().unwrap().iter().find(|c| c["topic"] == *topic).unwrap();
                    channels.push(c["id"].as_u64().unwrap() as u32);
                }
            }
        }
    }
    let subs: Vec<Value> =
        channels.iter().enumerate().map(|(i, c)| json!({"id": 100 + i as u32, "channelId": c})).collect();
    ws.send(Message::Text(json!({"op": "subscribe", "subscriptions": subs}).to_string().into())).await.unwrap();
    (ws, channels)
}

#[derive(Default, Debug)]
struct Got {
    /// seq of experiment samples on subscription 100.
    seqs: Vec<u64>,
    /// samples with no experiment (the idle arm).
    idle: u64,
    finished: bool,
    statuses: Vec<Value>,
}

/// Reads Message Data until `until` holds (bounded by `secs`).
async fn read_until(ws: &mut Ws, id: i64, secs: u64, until: impl Fn(&Got) -> bool) -> Got {
    let mut got = Got::default();
    let deadline = Instant::now() + Duration::from_secs(secs);
    while !until(&got) {
        assert!(Instant::now() < deadline, "timed out: {got:?}");
        let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(10), ws.next()).await else {
            panic!("the connection went quiet: {got:?}")
        };
        match m {
            Message::Text(t) => got.statuses.push(serde_json::from_str(&t).unwrap()),
            Message::Binary(b) => {
                let (sub, _ts, payload) = server::parse_message_data(&b).unwrap();
                let v: Value = serde_json::from_slice(payload).unwrap();
                match sub {
                    100 if v["experiment"] == id => got.seqs.push(v["seq"].as_u64().unwrap()),
                    100 if v["experiment"].is_null() => got.idle += 1,
                    101 if v["experiment"] == id && v["event"] == "finished" => got.finished = true,
                    _ => {}
                }
            }
            _ => {}
        }
    }
    got
}

fn metric(m: &str, name: &str) -> f64 {
    m.lines().find(|l| l.starts_with(name)).and_then(|l| l.rsplit(' ').next()?.parse().ok()).unwrap_or(-1.0)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_stalled_foxglove_client_loses_the_oldest_and_holds_up_no_one() {
    let dir = temp_dir("foxglove-stall");
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let c = gw.client();
    let topics = ["/rigs/sim/samples", "/rigs/sim/events"];
    let mut stalled = Vec::new();
    for _ in 0..3 {
        stalled.push(foxglove(&gw, &gw.token, &topics, Some(4096)).await.0);
    }
    let (mut reader, _) = foxglove(&gw, &gw.token, &topics, None).await;
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 6})).await;
    let got = read_until(&mut reader, id, 60, |g| g.finished).await;
    assert_eq!(got.seqs, (0..3000).collect::<Vec<_>>(), "the reader got every sample, in order");
    // A stalled client that resumes is told it lost the oldest batches.
    for ws in stalled.iter_mut() {
        let g = read_until(ws, id, 60, |g| g.statuses.iter().any(|s| s["op"] == "status" && s["level"] == 1)).await;
        let s = g.statuses.iter().find(|s| s["op"] == "status").unwrap();
        assert!(s["message"].as_str().unwrap().contains("lost the oldest"), "{s}");
    }
    let (_, v) = get(&c, &format!("{}/api/v1/experiments/{id}", gw.url)).await;
    assert_eq!(v["sample_count"], 3000, "the record is whole");
    let m = c.get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    assert_eq!(metric(&m, "rig_gateway_foxglove_clients "), 4.0, "{m}");
    assert!(metric(&m, "rig_gateway_foxglove_frames_dropped_total ") > 0.0, "{m}");
    assert!(metric(&m, "rig_gateway_foxglove_messages_sent_total ") >= 3000.0, "{m}");
    assert_eq!(metric(&m, "rig_gateway_live_batches_dropped_total "), 0.0, "the hub never fell behind");
    drop(stalled);
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn another_students_run_is_withheld_from_a_foxglove_viewer() {
    let dir = temp_dir("foxglove-private");
    user_add(&dir, "admin", "admin");
    user_add(&dir, "ana", "student");
    user_add(&dir, "ben", "student");
    let (ana, ben) = (token_for(&dir, "ana"), token_for(&dir, "ben"));
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off"]);
    let topics = ["/rigs/sim/samples", "/rigs/sim/events"];
    let (mut ws, _) = foxglove(&gw, &ben, &topics, None).await;
    let _ = read_until(&mut ws, 0, 30, |g| g.idle > 0).await;
    let a = client_with(&ana);
    let id = submit(&a, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 1})).await;
    let got = read_until(&mut ws, id, 60, |g| g.statuses.iter().any(|s| s["level"] == 0)).await;
    let s = got.statuses.iter().find(|s| s["level"] == 0).unwrap();
    assert!(s["message"].as_str().unwrap().contains("private"), "{s}");
    let done = wait_done(&a, &gw.url, id).await;
    assert_eq!(done["status"], "succeeded");
    // Once it has ended the idle arm's samples flow again; none of ana's reached ben.
    let after = read_until(&mut ws, id, 60, |g| g.idle > 50).await;
    assert!(got.seqs.is_empty() && after.seqs.is_empty() && !got.finished && !after.finished, "{got:?} {after:?}");
    gw.stop();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_slot_holder_is_warned_in_a_foxglove_status_before_the_slot_ends() {
    let dir = temp_dir("foxglove-slot");
    let cfg = dir.join("gw.toml");
    // A minute's slot, warned 57 s before its end: the warning comes 3 s in (or at once, if
    // the gateway sees the slot late), and nothing here waits for the slot's end.
    std::fs::write(&cfg, "[bookings]\nwarn_before_s = [57]\n").unwrap();
    user_add(&dir, "admin", "admin");
    user_add(&dir, "ana", "student");
    user_add(&dir, "ben", "student");
    let (ana, ben) = (token_for(&dir, "ana"), token_for(&dir, "ben"));
    let gw = Gateway::start_with(&dir, &["--zenoh-listen", "off", "--config", cfg.to_str().unwrap()]);
    let topics = ["/rigs/sim/samples", "/rigs/sim/events"];
    let (mut a, _) = foxglove(&gw, &ana, &topics, None).await;
    let (mut b, _) = foxglove(&gw, &ben, &topics, None).await;
    // ben reads all along, until half a second (250 samples) after ana has her warning: so
    // his not being told is not for having stopped listening.
    let ana_warned = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = ana_warned.clone();
    let ben_reads = tokio::spawn(async move {
        let seen_at = std::cell::Cell::new(None);
        read_until(&mut b, 0, 60, move |g| {
            if seen_at.get().is_none() && flag.load(std::sync::atomic::Ordering::Acquire) {
                seen_at.set(Some(g.idle));
            }
            seen_at.get().is_some_and(|n| g.idle >= n + 250)
        })
        .await
    });
    let at =
        |ms: i64| jiff::Timestamp::from_millisecond(jiff::Timestamp::now().as_millisecond() + ms).unwrap().to_string();
    let (st, slot) = post(
        &gw.client(),
        &format!("{}/api/v1/bookings", gw.url),
        &json!({"rig": "sim", "start": at(0), "end": at(60_000), "user": "ana"}),
    )
    .await;
    assert_eq!(st, 201, "{slot}");
    let warned = |g: &Got| g.statuses.iter().any(|s| s["message"].as_str().is_some_and(|m| m.contains("your slot")));
    let got = read_until(&mut a, 0, 30, warned).await;
    ana_warned.store(true, std::sync::atomic::Ordering::Release);
    let s = got.statuses.iter().find(|s| s["message"].as_str().is_some_and(|m| m.contains("your slot"))).unwrap();
    assert_eq!(s["level"], 1, "a warning: {s}");
    assert!(s["message"].as_str().unwrap().contains("sim"), "{s}");
    assert_eq!(s["id"], format!("booking-ending-{}", slot["id"]), "{s}");
    // ben is not told of ana's slot.
    let seen = ben_reads.await.unwrap();
    assert!(!warned(&seen), "{:?}", seen.statuses);
    gw.stop();
}

/// Every command block of README.md and clients/python/README.md, in order, as written
/// (`tests/readme/run_blocks.py`: the ports and `cargo run` become this run's binary and
/// ports, nothing else): the gateway it starts, the token, the curl experiment and its CSV,
/// a booking an hour ahead, MCAP, the Python client, the configuration fragments, backup
/// and prune, the identify-design-verify workflow. A block without its `<!-- readme: KIND
/// -->` comment fails, so a new one cannot go untested.
#[test]
fn the_readmes_command_blocks_run_as_written() {
    let work = temp_dir("readme");
    let bin_dir =
        std::path::Path::new(env!("CARGO_BIN_EXE_rig-gateway")).parent().unwrap().to_str().unwrap().to_string();
    let (ok, out) = python(
        &[
            &repo("tests/readme/run_blocks.py"),
            "--bin-dir",
            &bin_dir,
            "--repo",
            &repo(""),
            "--work",
            work.to_str().unwrap(),
            "--python",
            &venv_python(),
        ],
        &[],
        None,
    );
    let v = last_json(&out);
    assert!(ok && v["ok"] == true, "{out}");
    let blocks = v["blocks"].as_array().unwrap();
    let ran = blocks.iter().filter(|b| b["kind"] != "skip").count();
    assert!(ran >= 15 && blocks.iter().all(|b| b["ok"] == true), "{v}");
    // What the blocks made is there: the CSV, the MCAP of the run, the figures.
    for f in ["run1.csv", "result.csv", "figs/fig7_joint_angle.png"] {
        assert!(work.join(f).is_file(), "{f}");
    }
}
