//! Gateway figures (issue: experiments as REST jobs). Prints a table; no assertions.
//!
//!     cargo bench -p server --bench gateway -- [--jobs 500]
//!
//! * end to end: N batch jobs of 5 s submitted over HTTP (64 in flight), until every one is
//!   stored with its metrics: jobs/s;
//! * sample ingest: 2 000 000 samples into SQLite through the store's writer: rows/s;
//! * CSV export of a 60 s experiment (30 000 samples) over HTTP: median of 10;
//! * gateway memory: RSS idle, and the peak while 20 jobs of 60 s are in flight.
#![allow(clippy::print_stdout)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use rt_core::sample::Sample;
use serde_json::{json, Value};
use server::config::{Config, RigConfig};
use server::{NewExperiment, Store};

fn arg(name: &str, default: usize) -> usize {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

async fn wait_all(c: &reqwest::Client, base: &str, ids: &[i64]) -> usize {
    let mut ok = 0;
    for id in ids {
        loop {
            let v: Value =
                c.get(format!("{base}/api/v1/experiments/{id}?wait=30")).send().await.unwrap().json().await.unwrap();
            match v["status"].as_str().unwrap() {
                "queued" | "running" => continue,
                "succeeded" => {
                    ok += 1;
                    break;
                }
                other => panic!("job {id} ended {other}: {v}"),
            }
        }
    }
    ok
}

async fn submit_many(c: &reqwest::Client, base: &str, n: usize, duration: f64) -> Vec<i64> {
    let sem = Arc::new(tokio::sync::Semaphore::new(64));
    let mut tasks = Vec::new();
    for k in 0..n {
        let (c, base, sem) = (c.clone(), base.to_string(), sem.clone());
        tasks.push(tokio::spawn(async move {
            let _p = sem.acquire().await.unwrap();
            let r = c
                .post(format!("{base}/api/v1/experiments"))
                .json(&json!({"rig": "sim", "seed": k, "duration_s": duration}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 202);
            r.json::<Value>().await.unwrap()["id"].as_i64().unwrap()
        }));
    }
    let mut ids = Vec::new();
    for t in tasks {
        ids.push(t.await.unwrap());
    }
    ids
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let jobs = arg("--jobs", 500);
    let dir = std::env::temp_dir().join(format!("rig-gw-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let workers = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
    let config = Config {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.clone(),
        workers,
        batch_nice: 3,
        max_body_bytes: 65536,
        rt_priority: None,
        heartbeat_ms: 1000,
        rigs: vec![RigConfig {
            id: "sim".into(),
            kind: server::config::RigKind::Sim,
            payload: Default::default(),
            pacing: server::config::RigPacing::Paced,
            hw: None,
            cpu: None,
            spin_us: 0,
            camera: None,
        }],
        zenoh: server::config::ZenohMode::Off,
        zenoh_prefix: "lab".into(),
        cors_origins: Vec::new(),
        camera_record: Default::default(),
        limits: Default::default(),
        storage: Default::default(),
        bookings: Default::default(),
        // A student's submissions pass the quota check (two lookups); limits high enough
        // that the bench's jobs all fit.
        quotas: server::config::Quotas {
            max_live_jobs: Some(1_000_000),
            jobs_per_hour: Some(1_000_000),
            analyses_per_hour: None,
        },
        fleet: Default::default(),
        zenoh_security: Default::default(),
        http: Default::default(),
        zenoh_telemetry: None,
        public_url: None,
        sso: None,
        password_login: true,
    };
    let listener = tokio::net::TcpListener::bind(config.listen).await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let state = server::AppState::start(config).await.unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let srv = tokio::spawn(server::run(listener, state.clone(), async move {
        let _ = stop_rx.await;
    }));
    // Every request authenticated, as in the lab: a student's API token (the quota check
    // runs), or the admin's with `--as-admin 1`.
    let user = if arg("--as-admin", 0) == 1 { "admin" } else { "ada" };
    if user == "ada" {
        state.accounts().add_user("ada", server::Role::Student, "bench-password").await.unwrap();
    }
    let token = state.accounts().create_token(user, server::Scopes::all(), None).await.unwrap();
    let mut auth = reqwest::header::HeaderMap::new();
    auth.insert(reqwest::header::AUTHORIZATION, format!("Bearer {token}").parse().unwrap());
    let c = reqwest::Client::builder()
        .pool_max_idle_per_host(64)
        .timeout(Duration::from_secs(120))
        .default_headers(auth)
        .build()
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let idle_rss = rss_kb();
    println!("# gateway benchmarks ({workers} batch workers, release build, data in {}, as {user})", dir.display());
    println!();
    println!("| benchmark | measured |");
    println!("|---|---|");

    // End to end.
    let _ = submit_many(&c, &base, 20, 5.0).await; // warm-up
    let t0 = Instant::now();
    let ids = submit_many(&c, &base, jobs, 5.0).await;
    let ok = wait_all(&c, &base, &ids).await;
    let dt = t0.elapsed().as_secs_f64();
    println!("| sim jobs end to end (5 s experiments, submit -> stored -> metrics) | {ok} jobs in {dt:.2} s = **{:.0} jobs/s** |", ok as f64 / dt);

    // Ingest through the writer.
    let store = Store::open(&dir.join("ingest")).await.unwrap();
    let id = store
        .insert(NewExperiment {
            rig: "sim".into(),
            owner: "bench".into(),
            pacing: "batch".into(),
            request: "{}".into(),
            derived: "{}".into(),
            stability: "{}".into(),
            ticks: 2_000_000,
            note: None,
            audit: None,
        })
        .await
        .unwrap();
    let sink = store.sink();
    let n = 2_000_000usize;
    let t0 = Instant::now();
    for chunk in 0..n / 1000 {
        let batch: Vec<Sample> = (0..1000)
            .map(|k| {
                let seq = (chunk * 1000 + k) as u64;
                let x = seq as f64 * 1e-6;
                Sample {
                    t: seq as f64 * 0.002,
                    seq,
                    theta_t_ref: x,
                    theta_m_ref: x,
                    theta_m: x,
                    theta_t: x,
                    theta_t_est: x,
                    gamma_c: x,
                    voltage: x,
                    flags: 0,
                }
            })
            .collect();
        sink.send(id, batch).await.unwrap();
    }
    store.flush().await.unwrap();
    let dt = t0.elapsed().as_secs_f64();
    assert_eq!(store.sample_count(id).await.unwrap(), n as u64);
    println!(
        "| sample ingest into SQLite (batches of 1000, group commit, WAL) | {n} rows in {dt:.2} s = **{:.0} rows/s** |",
        n as f64 / dt
    );
    store.checkpoint().await.unwrap();
    let db_bytes = std::fs::metadata(dir.join("ingest").join("gateway.sqlite")).unwrap().len();
    let per = db_bytes as f64 / n as f64;
    println!(
        "| disk cost of a stored sample (the ingest database after a checkpoint) | {:.1} MB for {n} samples = \
         **{per:.1} bytes/sample** = {:.2} MB per minute of 500 Hz record |",
        db_bytes as f64 / 1e6,
        per * 500.0 * 60.0 / 1e6
    );

    // CSV export of a 60 s experiment.
    let ids = submit_many(&c, &base, 1, 60.0).await;
    wait_all(&c, &base, &ids).await;
    let mut times = Vec::new();
    let mut bytes = 0;
    for _ in 0..10 {
        let t0 = Instant::now();
        let b = c
            .get(format!("{base}/api/v1/experiments/{}/samples?format=csv", ids[0]))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        bytes = b.len();
    }
    times.sort_by(f64::total_cmp);
    println!(
        "| CSV export of a 60 s experiment (30 000 samples, {:.1} MB) | median **{:.1} ms** (min {:.1}, max {:.1}) |",
        bytes as f64 / 1e6,
        times[5],
        times[0],
        times[9]
    );

    // Memory.
    let before = rss_kb();
    let ids = submit_many(&c, &base, 20, 60.0).await;
    let peak = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let p2 = peak.clone();
    let sampler = tokio::spawn(async move {
        loop {
            p2.fetch_max(rss_kb(), std::sync::atomic::Ordering::Relaxed);
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    });
    wait_all(&c, &base, &ids).await;
    sampler.abort();
    println!(
        "| gateway RSS | idle after start-up **{:.1} MB**; peak while 20 sim jobs of 60 s run **{:.1} MB** (before them {:.1} MB) |",
        idle_rss as f64 / 1024.0,
        peak.load(std::sync::atomic::Ordering::Relaxed) as f64 / 1024.0,
        before as f64 / 1024.0
    );
    let _ = stop_tx.send(());
    let _ = srv.await;
    let _ = std::fs::remove_dir_all(&dir);
}
