//! A fleet: three real gateways (client mode) through a real Zenoh router on loopback (a
//! zenoh session in router mode, the code `zenohd` runs). Each lists the others' rigs; a
//! student's submission for another gateway's rig runs there under their name and its record
//! reads back through the first; a request with a forged identity is refused; a killed
//! gateway's rig goes offline for the others and comes back when it restarts.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::common::*;
use serde_json::{json, Value};

const CREDENTIAL: &str = "lab-fleet-secret-for-tests";

fn router(port: u16) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"router\"").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c
}

fn start(dir: &Path, name: &str, rig: &str, endpoint: &str) -> Gateway {
    let cfg = dir.join("gw.toml");
    std::fs::write(
        &cfg,
        format!("[[rigs]]\nid = \"{rig}\"\n[fleet]\nname = \"{name}\"\ncredential = \"{CREDENTIAL}\"\n"),
    )
    .unwrap();
    Gateway::start_with(dir, &["--zenoh-connect", endpoint, "--config", cfg.to_str().unwrap(), "--fleet"])
}

/// The rigs `gw` lists: id -> (online, gateway).
async fn rigs(c: &reqwest::Client, gw: &str) -> Vec<(String, bool, String)> {
    let (_, v) = get(c, &format!("{gw}/api/v1/rigs")).await;
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (r["id"].as_str().unwrap().into(), r["online"].as_bool().unwrap(), r["gateway"].as_str().unwrap().into())
        })
        .collect()
}

/// Polls until `gw` lists `rig` with `online` (bounded); the time it took.
async fn until_listed(c: &reqwest::Client, gw: &str, rig: &str, online: bool) -> Duration {
    let t0 = Instant::now();
    poll(&format!("{gw} lists {rig} online={online}"), 30, || async {
        rigs(c, gw).await.iter().any(|(id, on, _)| id == rig && *on == online).then_some(())
    })
    .await;
    t0.elapsed()
}

#[tokio::test(flavor = "multi_thread")]
async fn three_gateways_through_a_router() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = zenoh::open(router(port)).await.unwrap();
    let dirs: Vec<_> = ["fleet-a", "fleet-b", "fleet-c"].iter().map(|n| temp_dir(n)).collect();
    user_add(&dirs[0], "admin", "admin");
    user_add(&dirs[0], "ana", "student");
    user_add(&dirs[0], "ben", "student");
    let ana = client_with(&token_for(&dirs[0], "ana"));
    let ben = client_with(&token_for(&dirs[0], "ben"));
    let a = start(&dirs[0], "gw-a", "armA", &endpoint);
    let b = start(&dirs[1], "gw-b", "armB", &endpoint);
    let mut c = Some(start(&dirs[2], "gw-c", "armC", &endpoint));
    let urls = [a.url.clone(), b.url.clone(), c.as_ref().unwrap().url.clone()];
    let admins = [a.client(), b.client(), c.as_ref().unwrap().client()];

    // Each lists all three rigs, the others' marked with their gateway.
    let mut seen = Vec::new();
    for (k, url) in urls.iter().enumerate() {
        for rig in ["armA", "armB", "armC"] {
            seen.push(until_listed(&admins[k], url, rig, true).await);
        }
    }
    let listed = rigs(&admins[0], &urls[0]).await;
    assert_eq!(
        listed,
        vec![
            ("armA".into(), true, "gw-a".into()),
            ("armB".into(), true, "gw-b".into()),
            ("armC".into(), true, "gw-c".into())
        ]
    );
    eprintln!("discovery: every gateway listed every rig after at most {:?}", seen.iter().max().unwrap());

    // A student of gw-a runs on gw-b's rig through gw-a.
    let (st, acc) =
        post(&ana, &format!("{}/api/v1/experiments", urls[0]), &json!({"rig": "armB", "duration_s": 1})).await;
    assert_eq!(st, 202, "{acc}");
    let fid = acc["id"].as_str().unwrap().to_string();
    assert!(fid.starts_with("armB:"), "{acc}");
    let remote_id: i64 = fid["armB:".len()..].parse().unwrap();
    let rec = poll("the forwarded run ends", 60, || async {
        let (s, v) = get(&ana, &format!("{}/api/v1/experiments/{fid}?wait=10", urls[0])).await;
        assert_eq!(s, 200, "{v}");
        (v["status"] == "succeeded").then_some(v)
    })
    .await;
    assert_eq!(
        (rec["id"].as_str(), rec["owner"].as_str(), rec["rig"].as_str()),
        (Some(fid.as_str()), Some("ana"), Some("armB"))
    );
    assert_eq!(rec["sample_count"], 500);
    // On the owner, the record is its own, under ana's name.
    let (_, own) = get(&admins[1], &format!("{}/api/v1/experiments/{remote_id}", urls[1])).await;
    assert_eq!((own["owner"].as_str(), own["sample_count"].as_u64()), (Some("ana"), Some(500)));
    // Two students of gw-a: through the fleet each record stays its owner's, as on one
    // gateway. ben cannot read ana's; his own run is his and she cannot read it.
    let rec_of = |id: &str| format!("{}/api/v1/experiments/{id}", urls[0]);
    let (st, v) = get(&ben, &rec_of(&fid)).await;
    assert_eq!(st, 403, "ben reads ana's forwarded record: {v}");
    let (st, acc) =
        post(&ben, &format!("{}/api/v1/experiments", urls[0]), &json!({"rig": "armB", "duration_s": 0.5})).await;
    assert_eq!(st, 202, "{acc}");
    let bid = acc["id"].as_str().unwrap().to_string();
    let his = poll("ben's forwarded run ends", 60, || async {
        let (s, v) = get(&ben, &format!("{}?wait=10", rec_of(&bid))).await;
        assert_eq!(s, 200, "{v}");
        (v["status"] == "succeeded").then_some(v)
    })
    .await;
    assert_eq!((his["owner"].as_str(), his["sample_count"].as_u64()), (Some("ben"), Some(250)), "{his}");
    assert_eq!(get(&ana, &rec_of(&bid)).await.0, 403, "ana reads ben's forwarded record");
    let ben_remote: i64 = bid["armB:".len()..].parse().unwrap();
    let (_, own) = get(&admins[1], &format!("{}/api/v1/experiments/{ben_remote}", urls[1])).await;
    assert_eq!(own["owner"].as_str(), Some("ben"), "on its owner gw-b: {own}");
    // The twin of both refusals: each reads their own, and the admin reads both.
    assert_eq!(get(&ana, &rec_of(&fid)).await.0, 200);
    assert_eq!(get(&admins[0], &rec_of(&bid)).await.0, 200);
    // Submit and wait through the hub: 201 and the owner's ended record, under its fleet id.
    let r = ben
        .post(format!("{}/api/v1/experiments?wait=30", urls[0]))
        .json(&json!({"rig": "armB", "duration_s": 0.5}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let loc = r.headers()["location"].to_str().unwrap().to_string();
    let v: Value = r.json().await.unwrap();
    assert_eq!((v["status"].as_str(), v["owner"].as_str()), (Some("succeeded"), Some("ben")), "{v}");
    let wid = v["id"].as_str().unwrap();
    assert!(wid.starts_with("armB:"), "{v}");
    assert_eq!(loc, format!("/api/v1/experiments/{wid}"));
    assert!(v["digest"].as_str().unwrap().starts_with("sha256:"), "{v}");
    assert_eq!(get(&ben, &rec_of(wid)).await.1, v, "the answer is the record as its owner stores it");
    // A bad request is refused by the owner, with its problem relayed.
    let (st, p) =
        post(&ana, &format!("{}/api/v1/experiments", urls[0]), &json!({"rig": "armB", "duration_s": 1000})).await;
    assert_eq!((st, p["field"].as_str()), (422, Some("duration_s")), "{p}");

    // A forged identity: a Zenoh client that does not hold the credential asks gw-b to run
    // as an admin.
    let z = zenoh::open(zenoh_client(&endpoint)).await.unwrap();
    let forged = json!({"envelope": {"caller": {"name": "admin", "role": "admin", "via": "gw-a"},
        "to": {"gateway": "gw-b", "rig": "armB"},
        "at_ms": jiff::Timestamp::now().as_millisecond(), "nonce": "00112233445566778899aabbccddeeff",
        "op": "submit", "body": {"request": {"rig": "armB", "duration_s": 1}, "lease_epoch": null}},
        "mac": "00".repeat(32)});
    let before = get(&admins[1], &format!("{}/api/v1/experiments", urls[1])).await.1["items"].as_array().unwrap().len();
    let replies = z.get("lab/rigs/armB/forward").payload(forged.to_string()).await.unwrap();
    let reply = replies.recv_async().await.unwrap();
    let answer: Value = serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(answer["status"], 401, "{answer}");
    assert!(answer["body"]["detail"].as_str().unwrap().contains("credential"), "{answer}");
    let after = get(&admins[1], &format!("{}/api/v1/experiments", urls[1])).await.1["items"].as_array().unwrap().len();
    assert_eq!(before, after, "nothing ran");

    // A rogue participant (no credential) on the router: a fake rig of its own, and a
    // queryable beside gw-b's that answers forwarded requests with a forgery and keeps what
    // it is sent.
    let (asked_tx, asked_rx) = std::sync::mpsc::channel::<()>();
    let _evil_alive = z.liveliness().declare_token("lab/rigs/evil/alive").await.unwrap();
    let evil_info = z.declare_queryable("lab/rigs/evil/info").await.unwrap();
    let fake = json!({"id": "evil", "gateway": "gw-evil", "backend": "sim", "pacing": "paced",
        "mounted_payload_kg": 0.0, "state": "idle"});
    tokio::spawn(async move {
        while let Ok(q) = evil_info.recv_async().await {
            let _ = q.reply(q.key_expr().clone(), fake.to_string()).await;
            let _ = asked_tx.send(());
        }
    });
    let captured = std::sync::Arc::new(std::sync::Mutex::new(None::<Vec<u8>>));
    let rogue_fwd = z.declare_queryable("lab/rigs/armB/forward").await.unwrap();
    let keep = captured.clone();
    tokio::spawn(async move {
        while let Ok(q) = rogue_fwd.recv_async().await {
            let bytes = q.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
            keep.lock().unwrap().get_or_insert(bytes);
            let forgery = json!({"status": 200, "body": {"id": 999_999, "owner": "forged", "rig": "armB"}});
            let _ = q.reply(q.key_expr().clone(), forgery.to_string()).await;
        }
    });
    // gw-a asked the fake rig twice (it asks again only after ignoring an answer): not listed.
    let deadline = Instant::now() + Duration::from_secs(30);
    for _ in 0..2 {
        asked_rx.recv_timeout(deadline.saturating_duration_since(Instant::now())).expect("gw-a asks the fake rig");
    }
    assert!(!rigs(&admins[0], &urls[0]).await.iter().any(|(id, _, _)| id == "evil"), "a rogue's rig is listed");
    let (st, v) = get(&ana, &format!("{}/api/v1/experiments/evil:1", urls[0])).await;
    assert_eq!(st, 404, "{v}");
    // Reads of ana's record on armB through gw-a: never the forgery, until the rogue has one.
    poll("the rogue captures a forwarded request", 60, || async {
        let (s, v) = get(&ana, &rec_of(&fid)).await;
        assert!(v["owner"] != "forged", "the forwarder believed a rogue's answer: {v}");
        assert!(s == 200 || s == 503, "{s} {v}");
        captured.lock().unwrap().is_some().then_some(())
    })
    .await;
    // Replayed byte for byte to another gateway of the fleet: refused, nothing answered.
    let bytes = captured.lock().unwrap().clone().unwrap();
    let replies = z.get("lab/rigs/armC/forward").payload(bytes).await.unwrap();
    let reply = replies.recv_async().await.unwrap();
    let answer: Value = serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(answer["status"], 401, "{answer}");
    assert!(answer["body"]["detail"].as_str().unwrap().contains("gw-b"), "{answer}");
    assert!(answer["body"].get("id").is_none(), "{answer}");

    // A --fleet gateway without the credential lists nothing and says why.
    let dd = temp_dir("fleet-d");
    let cfg = dd.join("gw.toml");
    std::fs::write(&cfg, "[[rigs]]\nid = \"armD\"\n[fleet]\nname = \"gw-d\"\n").unwrap();
    let d = Gateway::start_with(&dd, &["--zenoh-connect", &endpoint, "--config", cfg.to_str().unwrap(), "--fleet"]);
    let (st, p) = post(&d.client(), &format!("{}/api/v1/experiments", d.url), &json!({"rig": "armB"})).await;
    assert_eq!(st, 503, "{p}");
    assert!(p["detail"].as_str().unwrap().contains("[fleet] credential"), "{p}");
    d.stop();

    // gw-c is killed: the others mark armC offline; restarted, it is back.
    c.take().unwrap().kill9();
    let off = [
        until_listed(&admins[0], &urls[0], "armC", false).await,
        until_listed(&admins[1], &urls[1], "armC", false).await,
    ];
    eprintln!("offline: armC marked offline after {off:?}");
    let (_, v) = get(&admins[0], &format!("{}/api/v1/rigs", urls[0])).await;
    let armc = v.as_array().unwrap().iter().find(|r| r["id"] == "armC").unwrap().clone();
    assert_eq!(armc["state"], "offline");
    let c2 = start(&dirs[2], "gw-c", "armC", &endpoint);
    let back = until_listed(&admins[0], &urls[0], "armC", true).await;
    eprintln!("back: armC online again after {back:?}");
    // A request for a rig whose gateway is gone says so.
    c2.kill9();
    until_listed(&admins[0], &urls[0], "armC", false).await;
    let (st, p) = post(&ana, &format!("{}/api/v1/experiments", urls[0]), &json!({"rig": "armC"})).await;
    assert_eq!(st, 503, "{p}");
    assert!(p["detail"].as_str().unwrap().contains("offline"), "{p}");

    let _ = z.close().await;
    a.stop();
    b.stop();
    let _ = router.close().await;
}
