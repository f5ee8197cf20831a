//! Fifty rigs on one router: a soak of the fleet (issue 30). Prints tables; no assertions,
//! but it says plainly what was lost, if anything.
//!
//!     cargo bench -p server --bench soak -- [--rigs 50] [--minutes 10] [--students 40]
//!         [--viewers 10] [--kill-every 60] [--seed 1]
//!
//! On this one machine, each a process of its own:
//! * a Zenoh router on `tcp/127.0.0.1:PORT` (this binary again, `--router`: a zenoh session in
//!   router mode, the code `zenohd` runs), multicast scouting off;
//! * `--rigs` release gateways, each with one simulated rig (`arm-00`...) and a small
//!   footprint (no real-time scheduling, one batch worker, no camera: on a lab's floor each
//!   rig's camera is its own machine's work, not the fleet's), in client mode on the router,
//!   each its own fleet member (`gw-00`...) with the shared credential;
//! * one `--fleet` gateway (`hub`, its own rig `hub-arm`) that lists every rig and forwards;
//!   the students are its accounts.
//!
//! For `--minutes`, from this process:
//! * `--students` simulated students, each a loop with think times (mean 1 s, seeded): batch
//!   submissions (45 %) and realtime ones (20 %) for a random remote rig through the hub,
//!   reads of one of their records through the hub (25 %), and bookings of the hub's rig
//!   (10 %);
//! * live viewers: a Zenoh subscriber through the router on `--viewers` rigs' telemetry
//!   (latency = receipt minus the frame's `mono_ns`, the same CLOCK_MONOTONIC);
//! * a freshness probe: every 3 s a realtime run on one of the probe rigs (`arm-00`..
//!   `arm-02`, left to the probe), submitted to its owner; the lag from the owner showing the
//!   rig running (and idle again) to the hub's list showing it;
//! * a killer: every `--kill-every` s one gateway (not a probe rig's) is killed with SIGKILL,
//!   the time until the hub lists its rig offline is taken, and 5 s later it is restarted on
//!   its own data; the time until it is listed online again is taken.
//!
//! Then every acknowledged submission is waited for and read back through the hub: each must
//! end (succeeded, or aborted by its gateway's restart) and be readable. Memory is each
//! gateway's VmRSS and VmHWM from `/proc`; the router's CPU is read from `/proc/PID/stat`.
#![allow(clippy::print_stdout)]

mod support;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use support::common::{temp_dir, Gateway};
use support::*;

const CREDENTIAL: &str = "soak-fleet-credential-0123456789";
/// Rigs the freshness probe keeps to itself (and the killer spares).
const PROBES: usize = 3;

fn zcfg(mode: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", &format!("\"{mode}\"")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c
}

/// `--router --port P`: a Zenoh router until its stdin closes.
fn router_main() {
    let port = arg("--port", 7447);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let mut c = zcfg("router");
        c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
        let r = zenoh::open(c).await.expect("open the router");
        println!("ready");
        let _ = tokio::task::spawn_blocking(|| {
            let mut s = String::new();
            while std::io::stdin().read_line(&mut s).map(|n| n > 0).unwrap_or(false) {}
        })
        .await;
        let _ = r.close().await;
    });
}

/// A seeded xorshift: the students' choices and the killer's victims.
#[derive(Debug, Clone)]
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Exponential think time with mean `mean_ms`, at most 5x it.
    fn think(&mut self, mean_ms: f64) -> Duration {
        Duration::from_micros((-(1.0 - self.unit()).ln() * mean_ms * 1e3).min(mean_ms * 5e3) as u64)
    }
}

/// One member gateway: its rig, data, config and (while up) process.
struct Member {
    rig: String,
    dir: PathBuf,
    cfg: PathBuf,
    gw: Option<Gateway>,
    url: String,
    token: String,
}

fn member_toml(i: usize) -> String {
    format!(
        "rt_priority = 0\nworkers = 1\n[[rigs]]\nid = \"arm-{i:02}\"\ncamera = \"none\"\n[fleet]\nname = \"gw-{i:02}\"\ncredential = \"{CREDENTIAL}\"\n\
         [quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n"
    )
}

fn start_member(dir: &std::path::Path, cfg: &std::path::Path, ep: &str) -> Gateway {
    // Its log (errors only) beside its data, one file per start; counted at the end.
    let log = dir.join(format!("gw-{}.log", jiff::Timestamp::now().as_millisecond()));
    Gateway::start_logging(dir, &["--config", cfg.to_str().unwrap(), "--zenoh-connect", ep], "error", &log)
}

/// What the run measures, shared by its tasks.
#[derive(Default)]
struct Figures {
    submit_ms: Mutex<Vec<u64>>,
    read_ms: Mutex<Vec<u64>>,
    book_ms: Mutex<Vec<u64>>,
    /// (experiment id through the hub, rig).
    acked: Mutex<Vec<(String, String)>>,
    refused_offline: AtomicU64,
    refused_other: AtomicU64,
    booking_conflicts: AtomicU64,
    reads_offline: AtomicU64,
    errors: Mutex<BTreeMap<String, u64>>,
    fresh_ms: Mutex<Vec<u64>>,
    offline_ms: Mutex<Vec<u64>>,
    online_ms: Mutex<Vec<u64>>,
    kills: AtomicU64,
    tele_ns: Mutex<Vec<u64>>,
    tele_msgs: AtomicU64,
    tele_gaps: AtomicU64,
}

impl Figures {
    fn error(&self, what: String) {
        *self.errors.lock().unwrap().entry(what).or_default() += 1;
    }
}

fn ns_since(t0: Instant) -> u64 {
    t0.elapsed().as_nanos() as u64
}

/// The hub's view: rig -> (online, state).
async fn hub_rigs(c: &reqwest::Client, hub: &str) -> BTreeMap<String, (bool, String)> {
    let Ok(r) = c.get(format!("{hub}/api/v1/rigs")).send().await else { return BTreeMap::new() };
    let v: Value = r.json().await.unwrap_or_default();
    v.as_array()
        .into_iter()
        .flatten()
        .filter_map(|r| {
            Some((r["id"].as_str()?.to_string(), (r["online"].as_bool()?, r["state"].as_str()?.to_string())))
        })
        .collect()
}

/// Polls (every 20 ms, at most `secs`) until `f` holds; the time it took, or None.
async fn until<F, Fut>(secs: u64, mut f: F) -> Option<Duration>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(secs) {
        if f().await {
            return Some(t0.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    None
}

async fn student(
    name: String,
    token: String,
    hub: String,
    rigs: Vec<String>,
    seed: u64,
    stop: Arc<AtomicBool>,
    fig: Arc<Figures>,
) {
    let c = client_with(&token);
    let mut rng = Rng(seed | 1);
    let mut mine: Vec<String> = Vec::new();
    while !stop.load(Relaxed) {
        tokio::time::sleep(rng.think(1000.0)).await;
        let roll = rng.below(100);
        if roll < 65 {
            let rig = rigs[rng.below(rigs.len() as u64) as usize].clone();
            let body = if roll < 45 {
                json!({"rig": rig, "pacing": "batch", "duration_s": 1 + rng.below(3), "seed": rng.below(1000)})
            } else {
                json!({"rig": rig, "pacing": "realtime", "duration_s": 1})
            };
            let t0 = Instant::now();
            let r = c.post(format!("{hub}/api/v1/experiments")).json(&body).send().await;
            let dt = ns_since(t0);
            match r {
                Ok(r) if r.status() == 202 => {
                    fig.submit_ms.lock().unwrap().push(dt);
                    let v: Value = r.json().await.unwrap_or_default();
                    match v["id"].as_str() {
                        Some(id) => {
                            mine.push(id.to_string());
                            fig.acked.lock().unwrap().push((id.to_string(), rig));
                        }
                        None => fig.error(format!("a 202 without a fleet id: {v}")),
                    }
                }
                Ok(r) if r.status() == 503 => {
                    let _ = fig.refused_offline.fetch_add(1, Relaxed);
                }
                Ok(r) => {
                    fig.refused_other.fetch_add(1, Relaxed);
                    let s = r.status();
                    let v: Value = r.json().await.unwrap_or_default();
                    fig.error(format!("submit {s}: {}", v["detail"].as_str().unwrap_or("?")));
                }
                Err(e) => fig.error(format!("submit: {e}")),
            }
        } else if roll < 90 {
            let Some(id) = (!mine.is_empty()).then(|| mine[rng.below(mine.len() as u64) as usize].clone()) else {
                continue;
            };
            let t0 = Instant::now();
            let r = c.get(format!("{hub}/api/v1/experiments/{id}")).send().await;
            let dt = ns_since(t0);
            match r {
                Ok(r) if r.status() == 200 => fig.read_ms.lock().unwrap().push(dt),
                Ok(r) if r.status() == 503 => {
                    let _ = fig.reads_offline.fetch_add(1, Relaxed);
                }
                Ok(r) => fig.error(format!("read {}: {}", r.status(), r.text().await.unwrap_or_default())),
                Err(e) => fig.error(format!("read: {e}")),
            }
        } else {
            // A slot on the hub's own rig, one to seven days ahead, on the quarter hour.
            let at = jiff::Timestamp::now().as_second() / 900 * 900
                + 86_400 * (1 + rng.below(6) as i64)
                + 900 * rng.below(96) as i64;
            let start = jiff::Timestamp::from_second(at).unwrap();
            let end = jiff::Timestamp::from_second(at + 900).unwrap();
            let body = json!({"rig": "hub-arm", "start": start.to_string(), "end": end.to_string()});
            let t0 = Instant::now();
            let r = c.post(format!("{hub}/api/v1/bookings")).json(&body).send().await;
            let dt = ns_since(t0);
            match r {
                Ok(r) if r.status().is_success() => fig.book_ms.lock().unwrap().push(dt),
                // Taken by another student, or over this student's own limits: the rules at work.
                Ok(r) if r.status() == 409 || r.status() == 422 || r.status() == 403 => {
                    let _ = fig.booking_conflicts.fetch_add(1, Relaxed);
                }
                Ok(r) => fig.error(format!("booking {}: {}", r.status(), r.text().await.unwrap_or_default())),
                Err(e) => fig.error(format!("booking: {e}")),
            }
        }
    }
    let _ = name;
}

/// Every 3 s: a realtime run on a probe rig, submitted to its owner; the lag from the owner
/// showing a state to the hub showing it, for "running" and for "idle" again.
async fn freshness(
    members: Arc<Mutex<Vec<Member>>>,
    hub: String,
    hub_c: reqwest::Client,
    stop: Arc<AtomicBool>,
    fig: Arc<Figures>,
) {
    let mut k = 0usize;
    while !stop.load(Relaxed) {
        tokio::time::sleep(Duration::from_secs(3)).await;
        let (rig, url, token) = {
            let m = members.lock().unwrap();
            let p = &m[k % PROBES];
            (p.rig.clone(), p.url.clone(), p.token.clone())
        };
        k += 1;
        let owner = client_with(&token);
        let r = owner
            .post(format!("{url}/api/v1/experiments"))
            .json(&json!({"rig": rig, "pacing": "realtime", "duration_s": 1}))
            .send()
            .await;
        if !matches!(&r, Ok(r) if r.status() == 202) {
            fig.error(format!("probe submit on {rig} refused"));
            continue;
        }
        for want in ["running", "idle"] {
            let (mut at_owner, mut at_hub) = (None::<Instant>, None::<Instant>);
            let t0 = Instant::now();
            while (at_owner.is_none() || at_hub.is_none()) && t0.elapsed() < Duration::from_secs(20) {
                if at_owner.is_none() {
                    let v: Value = match owner.get(format!("{url}/api/v1/rigs")).send().await {
                        Ok(r) => r.json().await.unwrap_or_default(),
                        Err(_) => Value::Null,
                    };
                    let st = v
                        .as_array()
                        .and_then(|a| a.iter().find(|r| r["id"] == rig.as_str()))
                        .map(|r| r["state"].clone());
                    if st.as_ref().and_then(|s| s.as_str()) == Some(want) {
                        at_owner = Some(Instant::now());
                    }
                }
                if at_hub.is_none() && hub_rigs(&hub_c, &hub).await.get(&rig).is_some_and(|(_, s)| s == want) {
                    at_hub = Some(Instant::now());
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            match (at_owner, at_hub) {
                (Some(o), Some(h)) => {
                    fig.fresh_ms.lock().unwrap().push(h.saturating_duration_since(o).as_nanos() as u64)
                }
                _ => fig.error(format!("probe: {rig} never showed {want} on both within 20 s")),
            }
        }
    }
}

/// Every `every` s: SIGKILL one member (not a probe), time the hub's offline mark, restart it
/// 5 s later on its own data, time the hub's online mark.
async fn killer(
    members: Arc<Mutex<Vec<Member>>>,
    ep: String,
    hub: (String, reqwest::Client),
    every_and_seed: (u64, u64),
    stop: Arc<AtomicBool>,
    fig: Arc<Figures>,
) {
    let ((hub, hub_c), (every, seed)) = (hub, every_and_seed);
    let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    loop {
        let deadline = Instant::now() + Duration::from_secs(every);
        while Instant::now() < deadline {
            if stop.load(Relaxed) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let n = members.lock().unwrap().len();
        let i = PROBES + rng.below((n - PROBES) as u64) as usize;
        let (gw, rig) = {
            let mut m = members.lock().unwrap();
            (m[i].gw.take(), m[i].rig.clone())
        };
        let Some(gw) = gw else { continue };
        gw.kill9();
        fig.kills.fetch_add(1, Relaxed);
        match until(60, || async { hub_rigs(&hub_c, &hub).await.get(&rig).is_some_and(|(on, _)| !on) }).await {
            Some(d) => fig.offline_ms.lock().unwrap().push(d.as_nanos() as u64),
            None => fig.error(format!("{rig} was never listed offline after its gateway was killed")),
        }
        tokio::time::sleep(Duration::from_secs(5)).await;
        let (dir, cfg) = {
            let m = members.lock().unwrap();
            (m[i].dir.clone(), m[i].cfg.clone())
        };
        let ep2 = ep.clone();
        let gw = tokio::task::spawn_blocking(move || start_member(&dir, &cfg, &ep2)).await.unwrap();
        let t0 = Instant::now();
        {
            let mut m = members.lock().unwrap();
            m[i].url = gw.url.clone();
            m[i].token = gw.token.clone();
            m[i].gw = Some(gw);
        }
        match until(60, || async { hub_rigs(&hub_c, &hub).await.get(&rig).is_some_and(|(on, _)| *on) }).await {
            Some(_) => fig.online_ms.lock().unwrap().push(ns_since(t0)),
            None => fig.error(format!("{rig} never came back online after its restart")),
        }
    }
}

/// A Zenoh subscriber through the router on these rigs' telemetry.
async fn viewers(ep: String, rigs: Vec<String>, stop: Arc<AtomicBool>, fig: Arc<Figures>) {
    let mut c = zcfg("client");
    c.insert_json5("connect/endpoints", &format!("[\"{ep}\"]")).unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    let z = zenoh::open(c).await.expect("the viewers' session");
    let mut subs = Vec::new();
    for rig in rigs {
        let f = fig.clone();
        let next_tick = Mutex::new(None::<u64>);
        let sub = z
            .declare_subscriber(format!("lab/rigs/{rig}/telemetry"))
            .callback(move |s| {
                let now = rt_core::rt::clock::monotonic_ns();
                let Ok(v) = serde_json::from_slice::<Value>(&s.payload().to_bytes()) else { return };
                let Some(mono) = v["mono_ns"].as_u64() else { return };
                f.tele_msgs.fetch_add(1, Relaxed);
                f.tele_ns.lock().unwrap().push(now.saturating_sub(mono));
                let ticks: Vec<u64> =
                    v["samples"].as_array().into_iter().flatten().filter_map(|x| x["tick"].as_u64()).collect();
                if let (Some(&first), Some(&last)) = (ticks.first(), ticks.last()) {
                    let mut nt = next_tick.lock().unwrap();
                    // A restarted gateway starts its ticks again: only forward gaps count.
                    if let Some(want) = *nt {
                        if first > want {
                            f.tele_gaps.fetch_add(first - want, Relaxed);
                        }
                    }
                    *nt = Some(last + 1);
                }
            })
            .await
            .expect("subscribe");
        subs.push(sub);
    }
    while !stop.load(Relaxed) {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    drop(subs);
    let _ = z.close().await;
}

/// (VmRSS, VmHWM) of `pid`, MiB.
fn memory_mib(pid: u32) -> (f64, f64) {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let kb = |k: &str| {
        s.lines()
            .find_map(|l| l.strip_prefix(k))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (kb("VmRSS:") / 1024.0, kb("VmHWM:") / 1024.0)
}

fn row(name: &str, v: &mut [u64]) {
    let n = v.len();
    println!("| {name} | {n} | {:.2} | {:.2} | {:.2} | {:.2} |", pct(v, 0.5), pct(v, 0.99), pct(v, 0.999), pct(v, 1.0));
}

fn driver_main() {
    let (n, minutes, students, nview) = (
        arg("--rigs", 50) as usize,
        arg("--minutes", 10),
        arg("--students", 40) as usize,
        arg("--viewers", 10) as usize,
    );
    let (every, seed) = (arg("--kill-every", 60), arg("--seed", 1));
    assert!(n > PROBES + 1, "--rigs must be more than {}", PROBES + 1);
    let t_all = Instant::now();
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut router = Command::new(std::env::current_exe().unwrap())
        .args(["--router", "--port", &port.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the router");
    let mut lines = BufReader::new(router.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().and_then(Result::ok).as_deref(), Some("ready"), "the router did not start");
    let router_pid = router.id().to_string();

    // The members, four starting at a time.
    let t_start = Instant::now();
    let slots: Vec<(usize, PathBuf, PathBuf)> = (0..n)
        .map(|i| {
            let dir = temp_dir(&format!("soak-{i:02}"));
            let cfg = dir.join("gw.toml");
            std::fs::write(&cfg, member_toml(i)).unwrap();
            (i, dir, cfg)
        })
        .collect();
    let started: Mutex<Vec<Option<Member>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|s| {
        for chunk in slots.chunks(n.div_ceil(4)) {
            let (ep, started) = (&ep, &started);
            s.spawn(move || {
                for (i, dir, cfg) in chunk {
                    let gw = start_member(dir, cfg, ep);
                    let m = Member {
                        rig: format!("arm-{i:02}"),
                        dir: dir.clone(),
                        cfg: cfg.clone(),
                        url: gw.url.clone(),
                        token: gw.token.clone(),
                        gw: Some(gw),
                    };
                    started.lock().unwrap()[*i] = Some(m);
                }
            });
        }
    });
    let members: Vec<Member> = started.into_inner().unwrap().into_iter().map(Option::unwrap).collect();
    let members_up = t_start.elapsed();
    let rigs: Vec<String> = members.iter().map(|m| m.rig.clone()).collect();
    let members = Arc::new(Mutex::new(members));

    let hub_dir = temp_dir("soak-hub");
    let hub_cfg = hub_dir.join("gw.toml");
    std::fs::write(
        &hub_cfg,
        format!(
            "rt_priority = 0\n[[rigs]]\nid = \"hub-arm\"\n[fleet]\nname = \"hub\"\ncredential = \"{CREDENTIAL}\"\n\
             [quotas]\nmax_live_jobs = 0\njobs_per_hour = 0\n"
        ),
    )
    .unwrap();
    let hub = Gateway::start_logging(
        &hub_dir,
        &["--config", hub_cfg.to_str().unwrap(), "--zenoh-connect", &ep, "--fleet"],
        "error",
        &hub_dir.join("gw.log"),
    );
    let tokens: Vec<(String, String)> = (0..students)
        .map(|k| {
            let name = format!("s{k:03}");
            hub.cli(&["user", "add", &name, "--role", "student"]);
            let t = hub.cli(&["token", "create", "--user", &name]);
            (name, t)
        })
        .collect();

    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let hub_c = hub.client();
    let hub_url = hub.url.clone();
    let listed = rt.block_on(until(120, || async {
        let v = hub_rigs(&hub_c, &hub_url).await;
        rigs.iter().all(|r| v.get(r).is_some_and(|(on, _)| *on))
    }));
    let Some(listed) = listed else {
        panic!("the hub did not list all {n} rigs online within 120 s");
    };

    println!("# Fifty rigs on one router: the fleet soak");
    println!();
    println!(
        "{n} member gateways (one simulated rig each) and a `--fleet` hub on one Zenoh router, all on this {}-core \
         machine; {students} students, {nview} rigs' telemetry viewed through the router, a gateway killed every \
         {every} s; {minutes} min; seed {seed}",
        std::thread::available_parallelism().map_or(0, |c| c.get())
    );
    println!();
    println!(
        "set-up: {n} members started in {:.1} s; the hub listed every rig online {:.2} s after it started",
        members_up.as_secs_f64(),
        listed.as_secs_f64()
    );

    let fig = Arc::new(Figures::default());
    let stop = Arc::new(AtomicBool::new(false));
    let router_c0 = cpu_s(&router_pid);
    let t0 = Instant::now();
    let work: Vec<String> = rigs[PROBES..].to_vec();
    let mut tasks = Vec::new();
    for (k, (name, token)) in tokens.into_iter().enumerate() {
        tasks.push(rt.spawn(student(
            name,
            token,
            hub_url.clone(),
            work.clone(),
            seed.wrapping_mul(1000) + k as u64,
            stop.clone(),
            fig.clone(),
        )));
    }
    tasks.push(rt.spawn(freshness(members.clone(), hub_url.clone(), hub.client(), stop.clone(), fig.clone())));
    tasks.push(rt.spawn(killer(
        members.clone(),
        ep.clone(),
        (hub_url.clone(), hub.client()),
        (every, seed),
        stop.clone(),
        fig.clone(),
    )));
    tasks.push(rt.spawn(viewers(
        ep.clone(),
        rigs[PROBES..PROBES + nview.min(n - PROBES)].to_vec(),
        stop.clone(),
        fig.clone(),
    )));
    // Memory and CPU at mid-run and at the end of the load.
    let mut mid = None;
    while t0.elapsed() < Duration::from_secs(minutes * 60) {
        std::thread::sleep(Duration::from_secs(1));
        if mid.is_none() && t0.elapsed() > Duration::from_secs(minutes * 30) {
            let m = members.lock().unwrap();
            mid = Some(m.iter().filter_map(|m| m.gw.as_ref()).map(|g| memory_mib(g.pid())).collect::<Vec<_>>());
        }
    }
    stop.store(true, Relaxed);
    rt.block_on(async {
        for t in tasks {
            let _ = t.await;
        }
    });
    let load_s = t0.elapsed().as_secs_f64();
    let router_cores = (cpu_s(&router_pid) - router_c0) / load_s;
    let router_mem = memory_mib(router.id());
    let (end_mem, member_cpu): (Vec<(f64, f64)>, f64) = {
        let m = members.lock().unwrap();
        let gws: Vec<&Gateway> = m.iter().filter_map(|m| m.gw.as_ref()).collect();
        (gws.iter().map(|g| memory_mib(g.pid())).collect(), gws.iter().map(|g| cpu_s(&g.pid().to_string())).sum())
    };
    let hub_mem = memory_mib(hub.pid());

    // Nothing lost: every acknowledged submission ends and reads back through the hub.
    let acked = std::mem::take(&mut *fig.acked.lock().unwrap());
    let (ended, lost) = rt.block_on(async {
        let c = hub.client();
        let mut ended: BTreeMap<String, u64> = BTreeMap::new();
        let mut lost = Vec::new();
        for (id, rig) in &acked {
            let deadline = Instant::now() + Duration::from_secs(120);
            let last = loop {
                let r = c.get(format!("{hub_url}/api/v1/experiments/{id}?wait=5")).send().await;
                let (s, v) = match r {
                    Ok(r) => (r.status().as_u16(), r.json::<Value>().await.unwrap_or_default()),
                    Err(e) => (0, json!({"detail": e.to_string()})),
                };
                let st = v["status"].as_str().unwrap_or("").to_string();
                if s == 200 && !["queued", "running"].contains(&st.as_str()) {
                    break Ok(st);
                }
                if Instant::now() > deadline {
                    break Err(format!("{id} on {rig}: {s} {v}"));
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            };
            match last {
                Ok(st) => *ended.entry(st).or_default() += 1,
                Err(e) => lost.push(e),
            }
        }
        (ended, lost)
    });
    let total_s = t_all.elapsed().as_secs_f64();

    let kills = fig.kills.load(Relaxed);
    println!();
    println!("| figure | n | p50 ms | p99 ms | p99.9 ms | max ms |");
    println!("|---|---|---|---|---|---|");
    row("forwarded submission, POST to 202, through the hub", &mut fig.submit_ms.lock().unwrap());
    row("forwarded record read, through the hub", &mut fig.read_ms.lock().unwrap());
    row("booking of the hub's rig", &mut fig.book_ms.lock().unwrap());
    row("rig list freshness: the owner shows a state, then the hub", &mut fig.fresh_ms.lock().unwrap());
    row("offline detection: SIGKILL to the hub listing the rig offline", &mut fig.offline_ms.lock().unwrap());
    row("back: restarted gateway listening to the hub listing it online", &mut fig.online_ms.lock().unwrap());
    row("telemetry through the router: tick to subscriber", &mut fig.tele_ns.lock().unwrap());
    println!();
    let mem = |v: &[(f64, f64)]| {
        let rss: Vec<f64> = v.iter().map(|x| x.0).collect();
        let hwm = v.iter().map(|x| x.1).fold(0.0, f64::max);
        (rss.iter().sum::<f64>() / rss.len().max(1) as f64, rss.iter().copied().fold(0.0, f64::max), hwm)
    };
    let (mid_mean, mid_max, _) = mem(mid.as_deref().unwrap_or(&[]));
    let (end_mean, end_max, hwm) = mem(&end_mem);
    println!("| resource | figure |");
    println!("|---|---|");
    println!("| memory per member gateway, RSS at mid-run | mean {mid_mean:.1} MiB, max {mid_max:.1} MiB |");
    println!("| memory per member gateway, RSS at the end | mean {end_mean:.1} MiB, max {end_max:.1} MiB, peak (VmHWM) {hwm:.1} MiB |");
    println!("| the hub's memory | RSS {:.1} MiB, peak {:.1} MiB |", hub_mem.0, hub_mem.1);
    println!("| the router | {router_cores:.3} cores over the load, RSS {:.1} MiB |", router_mem.0);
    println!(
        "| the member gateways' CPU, all of them, over their lives (restarts reset theirs) | {:.2} cores |",
        member_cpu / total_s
    );
    println!();
    let submitted = acked.len();
    println!("| nothing lost | figure |");
    println!("|---|---|");
    println!("| acknowledged submissions (202) | {submitted} |");
    println!("| ended and read back through the hub | {} ({ended:?}) |", ended.values().sum::<u64>());
    println!("| **not ended or not readable** | **{}** |", lost.len());
    println!(
        "| refused: the rig's gateway offline (503, the student told so) | {} submissions, {} reads |",
        fig.refused_offline.load(Relaxed),
        fig.reads_offline.load(Relaxed)
    );
    println!("| refused otherwise | {} |", fig.refused_other.load(Relaxed));
    println!(
        "| bookings refused by the rules (taken, or over a student's limit) | {} |",
        fig.booking_conflicts.load(Relaxed)
    );
    println!("| gateways killed and restarted | {kills} |");
    println!(
        "| telemetry messages through the router | {} ({} ticks missing: lossy by design, TELEMETRY.md) |",
        fig.tele_msgs.load(Relaxed),
        fig.tele_gaps.load(Relaxed)
    );
    for e in lost.iter().take(10) {
        println!("lost: {e}");
    }
    for (e, k) in fig.errors.lock().unwrap().iter() {
        println!("error x{k}: {e}");
    }

    // What the gateways logged as errors (the hub's 503s for an offline rig among them).
    let mut logged: BTreeMap<String, u64> = BTreeMap::new();
    let dirs: Vec<PathBuf> = members.lock().unwrap().iter().map(|m| m.dir.clone()).chain([hub_dir.clone()]).collect();
    for d in dirs {
        for f in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if f.path().extension().is_some_and(|e| e == "log") {
                for l in std::fs::read_to_string(f.path()).unwrap_or_default().lines().filter(|l| l.contains("ERROR")) {
                    // The message without its time stamp or figures.
                    let msg =
                        l.split_once("ERROR").map_or(l, |x| x.1).trim().replace(|c: char| c.is_ascii_digit(), "#");
                    *logged.entry(msg).or_default() += 1;
                }
            }
        }
    }
    for (m, k) in &logged {
        println!("logged by the gateways x{k}: {m}");
    }

    drop(rt);
    let gws: Vec<Gateway> = members.lock().unwrap().iter_mut().filter_map(|m| m.gw.take()).collect();
    for g in gws {
        support::stop(g);
    }
    support::stop(hub);
    drop(router.stdin.take());
    let _ = router.wait();
}

fn main() {
    if std::env::args().any(|a| a == "--router") {
        router_main();
    } else {
        driver_main();
    }
}
