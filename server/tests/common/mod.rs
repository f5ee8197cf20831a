//! Starts the real `rig-gateway` binary on a loopback port chosen by the OS, with its own
//! data directory, and talks to it over HTTP like any client. The one test support of the
//! integration tests and of the benches (`benches/support` adds only what measures).
#![allow(dead_code)]

pub mod emu;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub struct Gateway {
    child: Option<Child>,
    pub url: String,
    pub dir: PathBuf,
    /// An admin API token, made with `rig-gateway token create` once the gateway runs.
    pub token: String,
}

/// `rig-gateway ARGS` to completion; its stdout (it must succeed).
pub fn cli(args: &[&str], dir: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
        .args(args)
        .arg("--data-dir")
        .arg(dir)
        .env("RIG_GATEWAY_LOG", "error")
        .output()
        .expect("run rig-gateway");
    assert!(out.status.success(), "rig-gateway {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Adds a user with `rig-gateway user add`; returns the password it printed.
pub fn user_add(dir: &Path, name: &str, role: &str) -> String {
    // --init: some tests add their users before the gateway's first start.
    let out = cli(&["user", "add", name, "--role", role, "--init"], dir);
    // "user NAME (ROLE) added; password (shown once): PASSWORD"
    out.trim().rsplit(' ').next().unwrap().to_string()
}

/// A new API token for `user` (all scopes).
pub fn token_for(dir: &Path, user: &str) -> String {
    cli(&["token", "create", "--user", user], dir).trim().to_string()
}

/// The Python of the test venv (`RIG_GATEWAY_TEST_PYTHON`, or `.venv/` that `./test.sh`
/// creates with the packages the interop, contract and browser tests use).
pub fn venv_python() -> String {
    std::env::var("RIG_GATEWAY_TEST_PYTHON").unwrap_or_else(|_| {
        let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python");
        assert!(
            Path::new(venv).exists(),
            "no Python venv: run ./test.sh, which creates .venv with eclipse-zenoh, websockets, schemathesis and Playwright"
        );
        venv.to_string()
    })
}

pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-gw-test-{name}-{}-{}", std::process::id(), rand_suffix()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rand_suffix() -> u64 {
    use std::time::{SystemTime, UNIX_EPOCH};
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64 % 1_000_000_007
}

impl Gateway {
    pub fn start(dir: &Path) -> Self {
        Self::start_with(dir, &[])
    }

    /// Zenoh is off unless `extra` configures it (tests run gateways side by side).
    pub fn start_with(dir: &Path, extra: &[&str]) -> Self {
        Self::spawn(dir, extra, "warn", Stdio::inherit())
    }

    /// Like [`Gateway::start_with`], logging errors only (the benches).
    pub fn start_quiet(dir: &Path, extra: &[&str]) -> Self {
        Self::spawn(dir, extra, "error", Stdio::inherit())
    }

    /// Like [`Gateway::start_with`], logging at `level` into `log` (a file).
    pub fn start_logging(dir: &Path, extra: &[&str], level: &str, log: &Path) -> Self {
        Self::spawn(dir, extra, level, Stdio::from(std::fs::File::create(log).unwrap()))
    }

    fn spawn(dir: &Path, extra: &[&str], level: &str, stderr: Stdio) -> Self {
        let zenoh_off: &[&str] =
            if extra.iter().any(|a| a.starts_with("--zenoh")) { &[] } else { &["--zenoh-listen", "off"] };
        let mut child = Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
            .args(["--listen", "127.0.0.1:0", "--data-dir"])
            .arg(dir)
            .args(extra)
            .args(zenoh_off)
            .env("RIG_GATEWAY_LOG", level)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("start rig-gateway");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(url) = line.strip_prefix("listening on ") {
                    let _ = tx.send(url.to_string());
                }
            }
        });
        let url = rx.recv_timeout(Duration::from_secs(60)).expect("the gateway says where it listens within 60 s");
        let token = token_for(dir, "admin");
        Self { child: Some(child), url, dir: dir.to_path_buf(), token }
    }

    /// SIGTERM and wait for a clean exit.
    pub fn stop(mut self) -> std::process::ExitStatus {
        let mut c = self.child.take().unwrap();
        // SAFETY: plain kill(2) on our child's pid.
        unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(s) = c.try_wait().unwrap() {
                return s;
            }
            assert!(Instant::now() < deadline, "gateway did not exit within 30 s of SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// kill -9.
    pub fn kill9(mut self) {
        let mut c = self.child.take().unwrap();
        c.kill().unwrap();
        c.wait().unwrap();
    }
}

impl Drop for Gateway {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// An HTTP client without credentials.
pub fn anonymous() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(120)).build().unwrap()
}

/// An HTTP client sending `token` as `Authorization: Bearer`.
pub fn client_with(token: &str) -> reqwest::Client {
    let mut h = reqwest::header::HeaderMap::new();
    h.insert(reqwest::header::AUTHORIZATION, format!("Bearer {token}").parse().unwrap());
    reqwest::Client::builder().timeout(Duration::from_secs(120)).default_headers(h).build().unwrap()
}

pub async fn post(c: &reqwest::Client, url: &str, body: &Value) -> (u16, Value) {
    let r = c.post(url).json(body).send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

pub async fn get(c: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = c.get(url).send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

/// Submits an experiment (must be accepted) and returns its id.
pub async fn submit(c: &reqwest::Client, base: &str, body: &Value) -> i64 {
    let (s, v) = post(c, &format!("{base}/api/v1/experiments"), body).await;
    assert_eq!(s, 202, "{v}");
    v["id"].as_i64().unwrap()
}

/// Long-polls an experiment until it ends (bounded).
pub async fn wait_done(c: &reqwest::Client, base: &str, id: i64) -> Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let (s, v) = get(c, &format!("{base}/api/v1/experiments/{id}?wait=20")).await;
        assert_eq!(s, 200, "{v}");
        let st = v["status"].as_str().unwrap();
        if !["queued", "running"].contains(&st) {
            return v;
        }
        assert!(Instant::now() < deadline, "experiment {id} still {st} after 120 s");
    }
}

/// Polls `f` until it returns Some, with a deadline.
pub async fn poll<T, F, Fut>(what: &str, secs: u64, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Parses a CSV export: (metadata lines, header, rows).
pub fn parse_csv(text: &str) -> (Vec<String>, Vec<String>, Vec<Vec<String>>) {
    let mut meta = Vec::new();
    let mut lines = text.lines();
    let mut header = Vec::new();
    for l in lines.by_ref() {
        if let Some(m) = l.strip_prefix("# ") {
            meta.push(m.to_string());
        } else {
            header = l.split(',').map(str::to_string).collect();
            break;
        }
    }
    let rows = lines.map(|l| l.split(',').map(str::to_string).collect()).collect();
    (meta, header, rows)
}

/// A loopback TCP port that was free a moment ago (for Zenoh endpoints).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A Zenoh client of `endpoint` (a router, or a gateway's own listener), multicast
/// scouting off.
pub fn zenoh_client(endpoint: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c
}

/// Resident memory of a process, kB.
pub fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

impl Gateway {
    pub fn pid(&self) -> u32 {
        self.child.as_ref().unwrap().id()
    }
    /// `rig-gateway ARGS` on this gateway's data directory; its stdout, trimmed.
    pub fn cli(&self, args: &[&str]) -> String {
        cli(args, &self.dir).trim().to_string()
    }
    /// The WebSocket base URL (`ws://host:port`).
    pub fn ws_base(&self) -> String {
        self.url.replace("http://", "ws://")
    }
    pub fn ws_url(&self) -> String {
        self.url.replace("http://", "ws://") + "/api/v1/ws"
    }
    /// An HTTP client with this gateway's admin token.
    pub fn client(&self) -> reqwest::Client {
        client_with(&self.token)
    }
    /// The WebSocket request with this gateway's admin token.
    pub fn ws_request(&self) -> tokio_tungstenite::tungstenite::handshake::client::Request {
        self.ws_request_with(&self.token)
    }
    /// The WebSocket request with `token`.
    pub fn ws_request_with(&self, token: &str) -> tokio_tungstenite::tungstenite::handshake::client::Request {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let mut r = self.ws_url().into_client_request().unwrap();
        r.headers_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
        r
    }
}

/// A test that cannot run on this machine (no root, no tmpfs): it fails, unless
/// `RIG_GATEWAY_ALLOW_SKIP=1` says a skip is acceptable here (a developer's machine); CI never
/// sets it. A skip is written to `target/tmp/skipped-tests.txt` (under `CARGO_TARGET_DIR` if set), which `test.sh` prints.
/// Returns whether the caller should return early (skipped).
#[must_use]
pub fn cannot_run(test: &str, why: &str) -> bool {
    assert!(
        std::env::var("RIG_GATEWAY_ALLOW_SKIP").as_deref() == Ok("1"),
        "{test} cannot run here: {why} (RIG_GATEWAY_ALLOW_SKIP=1 lets it skip on a developer's machine)"
    );
    let list = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("skipped-tests.txt");
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(list).expect("skip list");
    let _ = std::io::Write::write_all(&mut f, format!("{test}: {why}\n").as_bytes());
    eprintln!("SKIPPED {test}: {why}");
    true
}

/// The CPUs in a `/proc` `Cpus_allowed_list` ("0-1", "0,2-3").
pub fn cpu_list(s: &str) -> Vec<usize> {
    s.trim()
        .split(',')
        .filter(|p| !p.is_empty())
        .flat_map(|p| match p.split_once('-') {
            Some((a, b)) => (a.parse().unwrap()..=b.parse().unwrap()).collect::<Vec<usize>>(),
            None => vec![p.parse().unwrap()],
        })
        .collect()
}

/// Every thread of process `pid`: (name, CPUs it may run on).
pub fn threads(pid: u32) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap().flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default().trim().to_string();
        let status = std::fs::read_to_string(t.path().join("status")).unwrap_or_default();
        if let Some(l) = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:")) {
            out.push((comm, cpu_list(l)));
        }
    }
    out
}

/// Every thread of process `pid`: (name, nice value), from `/proc/PID/task/TID/stat`.
pub fn thread_nice(pid: u32) -> Vec<(String, i32)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap().flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default().trim().to_string();
        let stat = std::fs::read_to_string(t.path().join("stat")).unwrap_or_default();
        // After the name's closing parenthesis: state is field 3, nice field 19.
        let nice = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(16)?.parse().ok());
        if let Some(n) = nice {
            out.push((comm, n));
        }
    }
    out
}
