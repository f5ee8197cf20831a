//! Storage faults against the real binary: a small filesystem that fills up (a tmpfs, when
//! the test runs as root as CI does), and an I/O error injected in the middle of a realtime
//! run. Every 202 must be accounted for (stored, or failed with a storage cause), ids unique,
//! 507 and health 503 while the fault lasts, and recovery without a restart.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common::*;
use futures::StreamExt;
use serde_json::{json, Value};

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The gateway's config file in `dir`, with `[storage]` keys.
fn config(dir: &Path, storage: &str) -> PathBuf {
    let p = dir.join("gw.toml");
    std::fs::write(&p, format!("[storage]\n{storage}\n")).unwrap();
    p
}

async fn health(c: &reqwest::Client, url: &str) -> (u16, Value) {
    get(c, &format!("{url}/api/v1/health")).await
}

/// Every experiment the gateway knows: (id, status, error).
async fn all(c: &reqwest::Client, url: &str) -> Vec<(i64, String, Option<String>)> {
    let (s, v) = get(c, &format!("{url}/api/v1/experiments?limit=200")).await;
    assert_eq!(s, 200, "{v}");
    v["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["id"].as_i64().unwrap(),
                e["status"].as_str().unwrap().to_string(),
                e["error"].as_str().map(str::to_string),
            )
        })
        .collect()
}

/// Every accepted id is stored and ended: succeeded, or failed with a storage cause.
async fn accounted(c: &reqwest::Client, url: &str, accepted: &[i64]) {
    let unique: HashSet<i64> = accepted.iter().copied().collect();
    assert_eq!(unique.len(), accepted.len(), "an id was handed out twice: {accepted:?}");
    let stored = all(c, url).await;
    for id in accepted {
        let Some((_, status, error)) = stored.iter().find(|(i, ..)| i == id) else {
            panic!("experiment {id} was accepted (202) but is not stored: {stored:?}")
        };
        let storage = error.as_deref().is_some_and(|e| e.starts_with("storage: "));
        assert!(
            status == "succeeded" || (status == "failed" && storage),
            "experiment {id} ended {status} ({error:?}), neither stored nor failed with a storage cause"
        );
    }
}

async fn ws_events(gw: &Gateway) -> Ws {
    let (mut ws, _) = tokio_tungstenite::connect_async(gw.ws_request()).await.unwrap();
    use futures::SinkExt;
    let sub = json!({"op": "subscribe", "rig": "sim", "rate_hz": 10, "events": true});
    ws.send(tokio_tungstenite::tungstenite::Message::Text(sub.to_string().into())).await.unwrap();
    ws
}

/// Reads events until one named `name` for experiment `id` arrives (bounded).
async fn event(ws: &mut Ws, name: &str, id: i64) -> Value {
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        let m = tokio::time::timeout(left, ws.next()).await.expect("event in time").expect("open").unwrap();
        if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "event" && v["event"] == name && v["experiment"] == id {
                return v;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn an_io_error_in_a_realtime_run_fails_it_safely_and_the_store_heals_without_a_restart() {
    let dir = temp_dir("storage-io");
    let fault = dir.join("fault");
    let cfg = config(&dir, &format!("fault_injection_file = {:?}", fault.to_str().unwrap()));
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    let mut ws = ws_events(&gw).await;
    let mut accepted = vec![submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 2})).await];
    assert_eq!(wait_done(&c, &gw.url, accepted[0]).await["status"], "succeeded");

    // A 20 s run on the arm; the disk starts failing once it is recording.
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 20})).await;
    accepted.push(id);
    poll("the run to record samples", 30, || {
        let c = c.clone();
        let url = format!("{}/api/v1/experiments/{id}", gw.url);
        async move {
            let (_, v) = get(&c, &url).await;
            (v["progress"].as_f64().unwrap_or(0.0) > 0.05).then_some(())
        }
    })
    .await;
    std::fs::write(&fault, "io").unwrap();

    // Viewers hear it at once; the arm stops safely (no fault latched on the rig).
    let e = event(&mut ws, "storage-fault", id).await;
    assert_eq!(e["detail"]["fault"], "io", "{e}");
    let rig = poll("the arm to stop", 30, || {
        let c = c.clone();
        let url = format!("{}/api/v1/rigs/sim", gw.url);
        async move {
            let (_, v) = get(&c, &url).await;
            v["current_job"].is_null().then_some(v)
        }
    })
    .await;
    assert!(rig["fault"].is_null(), "{rig}");

    // While the fault lasts: health 503 naming it, submissions 503 naming it, no id.
    let (s, h) = health(&c, &gw.url).await;
    assert_eq!(s, 503, "{h}");
    assert_eq!(h["storage"]["fault"], "io", "{h}");
    assert!(h["storage"]["detail"].as_str().unwrap().contains("storage: I/O error"), "{h}");
    let (s, p) = post(&c, &format!("{}/api/v1/experiments", gw.url), &json!({"rig": "sim", "duration_s": 1})).await;
    assert_eq!(s, 503, "{p}");
    assert!(p["detail"].as_str().unwrap().contains("storage: I/O error"), "{p}");
    assert!(p.get("id").is_none());

    // The fault clears: the store heals by itself, the run is recorded failed with the cause.
    std::fs::remove_file(&fault).unwrap();
    poll("health to recover", 30, || {
        let c = c.clone();
        let url = gw.url.clone();
        async move { (health(&c, &url).await.0 == 200).then_some(()) }
    })
    .await;
    let v = wait_done(&c, &gw.url, id).await;
    assert_eq!(v["status"], "failed", "{v}");
    assert_eq!(v["error"], "storage: I/O error", "{v}");
    assert!(v["sample_count"].as_u64().unwrap() < 10_000, "{v}");
    let fin = event(&mut ws, "finished", id).await;
    assert_eq!(fin["status"], "failed", "{fin}");
    let next = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 1})).await;
    accepted.push(next);
    let v = wait_done(&c, &gw.url, next).await;
    assert_eq!((v["status"].as_str(), v["sample_count"].as_u64()), (Some("succeeded"), Some(500)), "{v}");
    accounted(&c, &gw.url, &accepted).await;
    let m = c.get(format!("{}/metrics", gw.url)).send().await.unwrap().text().await.unwrap();
    let io_errors = m
        .lines()
        .find(|l| l.starts_with("rig_gateway_storage_errors_total{kind=\"io\"}"))
        .and_then(|l| l.rsplit(' ').next()?.parse::<u64>().ok());
    assert!(io_errors.is_some_and(|n| n > 0), "{m}");
    assert!(gw.stop().success());
}

/// A mounted tmpfs, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(path: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(path).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(path)
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Self(path.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fills the filesystem of `dir` to the last byte with a file of another program's.
fn fill(dir: &Path) -> PathBuf {
    use std::io::Write;
    let p = dir.join("someone-elses-file");
    let mut f = std::fs::File::create(&p).unwrap();
    let chunk = vec![0x5au8; 64 * 1024];
    while f.write_all(&chunk).is_ok() {}
    let small = [0x5au8; 512];
    while f.write_all(&small).is_ok() {}
    let _ = f.sync_all();
    p
}

#[tokio::test(flavor = "multi_thread")]
async fn a_full_filesystem_refuses_new_work_fails_what_it_must_and_heals_when_space_returns() {
    const TEST: &str = "storage::a_full_filesystem_refuses_new_work_fails_what_it_must_and_heals_when_space_returns";
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 && cannot_run(TEST, "mounting a tmpfs needs root (CI runs as root)") {
        return;
    }
    let dir = temp_dir("storage-full");
    let Some(mnt) = Tmpfs::mount(&dir.join("mnt"), "24m") else {
        // A container without CAP_SYS_ADMIN: the injected-fault test covers the same paths.
        let _ = cannot_run(TEST, "running as root, but this machine does not allow mount -t tmpfs");
        return;
    };
    let data = mnt.0.join("data");
    // A 1 MB watermark (so a 512 kB WAL) and a 1 MB reserve.
    let cfg = config(&dir, "min_free_mb = 1\nreserve_mb = 1");
    let gw = Gateway::start_with(&data, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    let url = format!("{}/api/v1/experiments", gw.url);

    // 60 s batch jobs one after another: those that fit are taken, the rest get 507.
    let mut accepted = Vec::new();
    let mut refused = Vec::new();
    for _ in 0..12 {
        let (s, v) = post(&c, &url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 60})).await;
        match s {
            202 => accepted.push(v["id"].as_i64().unwrap()),
            507 => refused.push(v),
            _ => panic!("{s} {v}"),
        }
    }
    assert!(!accepted.is_empty() && !refused.is_empty(), "accepted {accepted:?}, refused {refused:?}");
    let p = &refused[0];
    assert_eq!(p["status"], 507);
    assert!(p["detail"].as_str().unwrap().contains("storage.min_free_mb"), "{p}");
    for id in &accepted {
        assert_eq!(wait_done(&c, &gw.url, *id).await["status"], "succeeded", "admitted records fit");
    }

    // The filesystem is grown (as an admin would); then, while a realtime run records,
    // another program fills it to the last byte.
    let grown = std::process::Command::new("mount").args(["-o", "remount,size=32m"]).arg(&mnt.0).status().unwrap();
    assert!(grown.success());
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 30})).await;
    accepted.push(id);
    poll("the run to record samples", 30, || {
        let c = c.clone();
        let u = format!("{url}/{id}");
        async move { (get(&c, &u).await.1["progress"].as_f64().unwrap_or(0.0) > 0.03).then_some(()) }
    })
    .await;
    let filler = fill(&mnt.0);

    // The run fails with the cause, recorded even though the disk is still full (the
    // reserve), and the arm is stopped.
    let v = wait_done(&c, &gw.url, id).await;
    assert_eq!(v["status"], "failed", "{v}");
    assert_eq!(v["error"], "storage: disk full", "{v}");
    let (s, h) = health(&c, &gw.url).await;
    assert_eq!(s, 503, "{h}");
    assert!(!h["storage"]["ok"].as_bool().unwrap(), "{h}");
    let (s, p) = post(&c, &url, &json!({"rig": "sim", "duration_s": 1})).await;
    assert_eq!(s, 507, "{p}");

    // Space returns: health recovers without a restart, the reserve is put back, work runs.
    std::fs::remove_file(&filler).unwrap();
    // The reserve is put back by the next write that commits (a health probe, at most 2 s on).
    let h = poll("health to recover and the reserve to be back", 30, || {
        let c = c.clone();
        let u = gw.url.clone();
        async move {
            let (s, h) = health(&c, &u).await;
            (s == 200 && h["storage"]["reserve"] == true).then_some(h)
        }
    })
    .await;
    assert_eq!(h["ready"], true, "{h}");
    let next = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 10})).await;
    accepted.push(next);
    assert_eq!(wait_done(&c, &gw.url, next).await["status"], "succeeded");
    accounted(&c, &gw.url, &accepted).await;
    assert!(gw.stop().success());
}

fn sha(path: &Path) -> Vec<u8> {
    // Not cryptographic: equality of the bytes is what matters.
    std::fs::read(path).unwrap()
}

/// A file that is not ours in the data directory is refused at start, named, and left as it is.
#[tokio::test(flavor = "multi_thread")]
async fn a_foreign_or_damaged_database_is_refused_and_never_touched() {
    use sqlx::{Connection, Executor};
    let bin = env!("CARGO_BIN_EXE_rig-gateway");
    let refuse = |dir: &Path| {
        let out = std::process::Command::new(bin)
            .args(["--listen", "127.0.0.1:0", "--zenoh-listen", "off", "--data-dir"])
            .arg(dir)
            .env("RIG_GATEWAY_LOG", "error")
            .output()
            .unwrap();
        assert!(!out.status.success(), "the gateway started on a file that is not its own");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // Not SQLite at all.
    let dir = temp_dir("storage-notdb");
    let db = dir.join("gateway.sqlite");
    std::fs::write(&db, b"hello, these are my lecture notes\n").unwrap();
    let before = sha(&db);
    let err = refuse(&dir);
    assert!(err.contains("not an SQLite database"), "{err}");
    assert_eq!(sha(&db), before);
    // Another program's database.
    let dir = temp_dir("storage-foreign");
    let db = dir.join("gateway.sqlite");
    let mut c = sqlx::SqliteConnection::connect(&format!("sqlite://{}?mode=rwc", db.display())).await.unwrap();
    c.execute("CREATE TABLE students (name TEXT); INSERT INTO students VALUES ('ada')").await.unwrap();
    c.close().await.unwrap();
    let before = sha(&db);
    let err = refuse(&dir);
    assert!(err.contains("another program") && err.contains("students"), "{err}");
    assert_eq!(sha(&db), before);
    // Ours, damaged: a page in the middle overwritten.
    let dir = temp_dir("storage-damaged");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 60})).await;
    assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");
    assert!(gw.stop().success());
    let db = dir.join("gateway.sqlite");
    let mut bytes = std::fs::read(&db).unwrap();
    assert!(bytes.len() > 64 * 1024, "{}", bytes.len());
    // Page 2 onwards holds the schema's tables and indexes: garble a few of them.
    for b in &mut bytes[4096..4096 * 6] {
        *b ^= 0xa5;
    }
    std::fs::write(&db, &bytes).unwrap();
    let err = refuse(&dir);
    assert!(err.contains("damaged"), "{err}");
    assert_eq!(sha(&db), bytes);
}

/// `rig-gateway backup` while the gateway records; kill -9 in the middle of one leaves the
/// database whole and no file that looks like a finished backup.
#[tokio::test(flavor = "multi_thread")]
async fn backups_are_consistent_while_the_gateway_writes_and_a_killed_one_is_clearly_incomplete() {
    let bin = env!("CARGO_BIN_EXE_rig-gateway");
    let dir = temp_dir("storage-backup");
    let gw = Gateway::start(&dir);
    let c = gw.client();
    // ~24 MB of records.
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 600})).await);
    }
    for id in &ids {
        assert_eq!(wait_done(&c, &gw.url, *id).await["status"], "succeeded");
    }
    // A backup while a realtime run records.
    let live = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "realtime", "duration_s": 4})).await;
    let copy = dir.join("copy.sqlite");
    let out = std::process::Command::new(bin).arg("backup").arg("--data-dir").arg(&dir).arg(&copy).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("backed up"));
    assert_eq!(wait_done(&c, &gw.url, live).await["status"], "succeeded", "the writer was never blocked");
    // The copy is a whole gateway database: another gateway serves it.
    let restored = temp_dir("storage-restored");
    std::fs::copy(&copy, restored.join("gateway.sqlite")).unwrap();
    let gw2 = Gateway::start(&restored);
    for id in &ids {
        let (s, v) = get(&c, &format!("{}/api/v1/experiments/{id}", gw2.url)).await;
        assert_eq!((s, v["sample_count"].as_u64()), (200, Some(300_000)), "{v}");
    }
    assert!(gw2.stop().success());
    // The same name again is refused, never overwritten.
    let out = std::process::Command::new(bin).arg("backup").arg("--data-dir").arg(&dir).arg(&copy).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already exists"));

    // kill -9 while the copy is being written.
    let killed = dir.join("killed.sqlite");
    let partial = dir.join("killed.sqlite.partial");
    let mut child = std::process::Command::new(bin)
        .arg("backup")
        .arg("--data-dir")
        .arg(&dir)
        .arg(&killed)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !partial.exists() && !killed.exists() && std::time::Instant::now() < deadline {
        std::thread::yield_now();
    }
    child.kill().unwrap();
    child.wait().unwrap();
    if killed.exists() {
        // It finished first: then it is whole.
        let g = temp_dir("storage-killed-late");
        std::fs::copy(&killed, g.join("gateway.sqlite")).unwrap();
        let gw3 = Gateway::start(&g);
        assert_eq!(get(&c, &format!("{}/api/v1/experiments/{}", gw3.url, ids[0])).await.0, 200);
        assert!(gw3.stop().success());
    } else {
        assert!(partial.exists(), "the backup left nothing to show it started");
    }
    // The database is untouched and the gateway goes on.
    let id = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 1})).await;
    assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");
    assert!(gw.stop().success());
    let gw = Gateway::start(&dir);
    let (s, v) = get(&c, &format!("{}/api/v1/experiments/{}", gw.url, ids[4])).await;
    assert_eq!((s, v["sample_count"].as_u64()), (200, Some(300_000)), "{v}");
    assert!(gw.stop().success());
}

/// A student's `sqlite3` shell holding a read transaction never blocks the writer; the WAL
/// grows while it is held and is cut back once it is let go.
#[tokio::test(flavor = "multi_thread")]
async fn a_reader_holding_a_snapshot_never_blocks_the_writer_and_the_wal_comes_back() {
    use sqlx::{Connection, Executor};
    let dir = temp_dir("storage-reader");
    // A 2 MB WAL limit (half the watermark), so a few records pass it.
    let cfg = config(&dir, "min_free_mb = 4");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    let first = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 10})).await;
    assert_eq!(wait_done(&c, &gw.url, first).await["status"], "succeeded");
    let db = dir.join("gateway.sqlite");
    let wal = dir.join("gateway.sqlite-wal");
    let mut reader = sqlx::SqliteConnection::connect(&format!("sqlite://{}?mode=ro", db.display())).await.unwrap();
    reader.execute("BEGIN").await.unwrap();
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM experiments").fetch_one(&mut reader).await.unwrap();
    assert_eq!(n, 1);
    let mut ids = Vec::new();
    for _ in 0..4 {
        ids.push(submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 60})).await);
    }
    for id in &ids {
        assert_eq!(wait_done(&c, &gw.url, *id).await["status"], "succeeded", "the writer was blocked");
    }
    let held = std::fs::metadata(&wal).unwrap().len();
    assert!(held > 4_000_000, "the WAL should have grown past its limit while the snapshot is held: {held}");
    // The snapshot still sees one experiment (it is a consistent read).
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM experiments").fetch_one(&mut reader).await.unwrap();
    assert_eq!(n, 1);
    reader.execute("COMMIT").await.unwrap();
    reader.close().await.unwrap();
    // Let go: the next records checkpoint it and cut it back to the limit.
    poll("the WAL to be cut back", 60, || {
        let c = c.clone();
        let url = gw.url.clone();
        let wal = wal.clone();
        async move {
            let id = submit(&c, &url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 10})).await;
            wait_done(&c, &url, id).await;
            let len = std::fs::metadata(&wal).map(|m| m.len()).unwrap_or(0);
            (len <= 2_000_000).then_some(())
        }
    })
    .await;
    let (_, s) = get(&c, &format!("{}/api/v1/storage", gw.url)).await;
    assert_eq!(s["wal_limit_bytes"], 2_000_000, "{s}");
    assert!(gw.stop().success());
}

/// Pretends experiment `id` finished `days` days ago (the test cannot wait for days).
async fn age(db: &Path, id: i64, days: u32) {
    use sqlx::Connection;
    let mut c = sqlx::SqliteConnection::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    let at = format!("{}", jiff::Timestamp::now() - jiff::SignedDuration::from_hours(24 * i64::from(days)));
    sqlx::query("UPDATE experiments SET finished_at = ? WHERE id = ?").bind(at).bind(id).execute(&mut c).await.unwrap();
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn quotas_per_owner_and_retention_by_hand_and_by_policy() {
    let bin = env!("CARGO_BIN_EXE_rig-gateway");
    let dir = temp_dir("storage-quota");
    let cfg = config(&dir, "quota_mb_per_owner = 5");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let c = gw.client();
    let url = format!("{}/api/v1/experiments", gw.url);
    let ada = |s: f64| json!({"rig": "sim", "pacing": "batch", "duration_s": s, "owner": "ada"});
    let a1 = submit(&c, &gw.url, &ada(60.0)).await;
    let a2 = submit(&c, &gw.url, &ada(60.0)).await;
    // Queued and running records count: the third is refused before it exists.
    let (s, p) = post(&c, &url, &ada(60.0)).await;
    assert_eq!(s, 507, "{p}");
    let d = p["detail"].as_str().unwrap();
    assert!(d.contains("\"ada\"") && d.contains("storage.quota_mb_per_owner"), "{p}");
    let b1 = submit(&c, &gw.url, &json!({"rig": "sim", "pacing": "batch", "duration_s": 60, "owner": "bob"})).await;
    for id in [a1, a2, b1] {
        assert_eq!(wait_done(&c, &gw.url, id).await["status"], "succeeded");
    }
    let (_, st) = get(&c, &format!("{}/api/v1/storage", gw.url)).await;
    assert_eq!(st["owners"][0]["owner"], "ada", "{st}");
    assert_eq!(st["owners"][0]["stored_samples"], 60_000, "{st}");
    assert_eq!(st["bytes_per_minute_of_record"], st["bytes_per_sample"].as_u64().unwrap() * 30_000, "{st}");
    // Deleting one of her records frees her quota.
    assert_eq!(c.delete(format!("{url}/{a1}")).send().await.unwrap().status(), 204);
    let a3 = submit(&c, &gw.url, &ada(60.0)).await;
    assert_eq!(wait_done(&c, &gw.url, a3).await["status"], "succeeded");
    assert!(gw.stop().success());

    // Retention by hand: a2 "finished" ten days ago.
    let db = dir.join("gateway.sqlite");
    age(&db, a2, 10).await;
    let prune = |args: &[&str]| {
        let out = std::process::Command::new(bin).arg("prune").arg("--data-dir").arg(&dir).args(args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let dry = prune(&["--older-than-days", "7", "--dry-run"]);
    assert!(dry.contains("would remove the samples of 1 experiments") && dry.contains("30000 samples"), "{dry}");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let url = format!("{}/api/v1/experiments", gw.url);
    assert_eq!(c.get(format!("{url}/{a2}/samples")).send().await.unwrap().status(), 200, "a dry run removes nothing");
    assert!(gw.stop().success());
    let done = prune(&["--older-than-days", "7"]);
    assert!(done.contains("removed the samples of 1 experiments"), "{done}");
    let gw = Gateway::start_with(&dir, &["--config", cfg.to_str().unwrap()]);
    let url = format!("{}/api/v1/experiments", gw.url);
    let (_, v) = get(&c, &format!("{url}/{a2}")).await;
    assert!(v["samples_pruned_at"].is_string(), "{v}");
    assert!(v["metrics"].is_object(), "the metrics stay: {v}");
    assert_eq!(v["sample_count"], 30_000);
    let r = c.get(format!("{url}/{a2}/samples")).send().await.unwrap();
    assert_eq!(r.status(), 410);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    assert!(r.text().await.unwrap().contains("retention policy"));
    let (_, v) = get(&c, &format!("{url}/{a3}/samples?format=json")).await;
    assert_eq!(v["samples"].as_array().map(Vec::len), Some(30_000), "newer records keep their samples");
    assert!(gw.stop().success());

    // Retention by policy: the gateway prunes at start and then hourly.
    age(&db, b1, 40).await;
    let cfg2 = config(&dir, "retention_days = 30");
    let gw = Gateway::start_with(&dir, &["--config", cfg2.to_str().unwrap()]);
    let url = format!("{}/api/v1/experiments", gw.url);
    poll("the retention policy to prune", 30, || {
        let c = c.clone();
        let u = format!("{url}/{b1}");
        async move { get(&c, &u).await.1["samples_pruned_at"].is_string().then_some(()) }
    })
    .await;
    let (_, v) = get(&c, &format!("{url}/{a3}")).await;
    assert!(v.get("samples_pruned_at").is_none(), "{v}");
    assert!(gw.stop().success());
}
