//! What the benches that drive the real binary share: arguments, percentiles, starting the
//! gateway on loopback with a token, submitting and waiting.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

use serde_json::{json, Value};

/// `--name VALUE` from the command line, or `default`.
pub fn arg(name: &str, default: u64) -> u64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The `q` quantile of `v` (ns), in ms; NaN if empty.
pub fn pct(v: &mut [u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1] as f64 / 1e6
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// An HTTP client sending `token`.
pub fn client(token: &str) -> reqwest::Client {
    let mut auth = reqwest::header::HeaderMap::new();
    auth.insert(reqwest::header::AUTHORIZATION, format!("Bearer {token}").parse().unwrap());
    reqwest::Client::builder().default_headers(auth).build().unwrap()
}

/// The release gateway, started on a loopback port with its own data directory.
pub struct Gateway {
    pub child: Child,
    pub base: String,
    pub dir: PathBuf,
    pub admin_token: String,
}

impl Gateway {
    /// Starts `rig-gateway` with `toml` as its config and `args`; creates the admin's token.
    pub fn start(name: &str, toml: &str, args: &[&str]) -> Self {
        let dir = std::env::temp_dir().join(format!("rig-gw-{name}-bench-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("gw.toml");
        std::fs::write(&cfg, toml).unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
            .args(["--listen", "127.0.0.1:0"])
            .args(args)
            .arg("--data-dir")
            .arg(&dir)
            .arg("--config")
            .arg(&cfg)
            .env("RIG_GATEWAY_LOG", "error")
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the gateway");
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        let base = line.trim().strip_prefix("listening on ").unwrap().to_string();
        // Keep reading what it prints later (a closed pipe would make its next print fail).
        std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
        let mut gw = Self { child, base, dir, admin_token: String::new() };
        gw.admin_token = gw.cli(&["token", "create", "--user", "admin"]);
        gw
    }

    /// A `rig-gateway` command on this gateway's data directory; its stdout.
    pub fn cli(&self, args: &[&str]) -> String {
        let out = Command::new(env!("CARGO_BIN_EXE_rig-gateway"))
            .args(args)
            .arg("--data-dir")
            .arg(&self.dir)
            .env("RIG_GATEWAY_LOG", "error")
            .output()
            .expect("rig-gateway cli");
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }

    pub fn ws_base(&self) -> String {
        self.base.replace("http://", "ws://")
    }

    pub fn stop(mut self) {
        // SAFETY: kill(2) on our child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Submits an experiment on `rig` (realtime, `secs` long); its id.
pub async fn run_exp(c: &reqwest::Client, base: &str, rig: &str, secs: f64) -> i64 {
    submit(c, base, &json!({"rig": rig, "pacing": "realtime", "duration_s": secs})).await
}

/// Submits `body`; its id.
pub async fn submit(c: &reqwest::Client, base: &str, body: &Value) -> i64 {
    let r: Value = c.post(format!("{base}/api/v1/experiments")).json(body).send().await.unwrap().json().await.unwrap();
    r["id"].as_i64().unwrap_or_else(|| panic!("{r}"))
}

/// Waits for experiment `id` to end.
pub async fn wait(c: &reqwest::Client, base: &str, id: i64) -> Value {
    loop {
        let v: Value =
            c.get(format!("{base}/api/v1/experiments/{id}?wait=30")).send().await.unwrap().json().await.unwrap();
        if !matches!(v["status"].as_str(), Some("queued" | "running")) {
            return v;
        }
    }
}

/// The `sim` rig's loop overruns so far (an admin's client: /metrics).
pub async fn overruns(admin: &reqwest::Client, base: &str) -> u64 {
    let m = admin.get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    m.lines()
        .find(|l| l.starts_with("rig_gateway_loop_overruns_total{rig=\"sim\"}"))
        .and_then(|l| l.rsplit(' ').next()?.parse().ok())
        .unwrap_or(0)
}

/// The largest N that passes `probe`: N doubles from `start` until it fails (or would pass
/// `max`), then the gap is bisected down to `step`. (largest passing N, the smallest failing
/// one seen, if any).
pub async fn largest_passing<F, Fut>(start: u64, max: u64, step: u64, mut probe: F) -> (u64, Option<u64>)
where
    F: FnMut(u64) -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let (mut n, mut pass, mut fail) = (start, 0u64, None);
    loop {
        if probe(n).await {
            pass = n;
        } else {
            fail = Some(n);
            break;
        }
        if n * 2 > max {
            break;
        }
        n *= 2;
    }
    while let Some(f) = fail {
        if f - pass <= step {
            break;
        }
        let mid = (pass + f) / 2 / step * step;
        if probe(mid).await {
            pass = mid;
        } else {
            fail = Some(mid);
        }
    }
    (pass, fail)
}
