//! The gateway behind the reverse proxies a lab puts in front of it, from the files as
//! shipped (`deploy/nginx/rig-gateway.conf`, `deploy/caddy/Caddyfile`; only their ports
//! changed): Debian's nginx rewrites `Host` (as a university's proxy chain may) and the whole
//! dashboard test runs through it in Chromium; Caddy carries a login, a write and a live
//! WebSocket. With `public_url` and `[http] trusted_proxies` set, the browser's writes are
//! the gateway's own origin, links the gateway returns start with the public address, and a
//! forwarded address is believed from the proxy only.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::*;
use serde_json::{json, Value};

/// A proxy process, killed with the test.
struct Proxy(Child);

impl Drop for Proxy {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn tool(name: &str, path: &str) -> String {
    assert!(Path::new(path).exists(), "no {path}: run ./test.sh, which installs Debian's {name}");
    path.to_string()
}

/// `text` with each `(from, to)` replaced; each `from` must be there (the shipped file
/// changed otherwise, and the test would no longer test it).
fn adapt(text: &str, edits: &[(&str, &str)]) -> String {
    let mut t = text.to_string();
    for (from, to) in edits {
        assert!(t.contains(from), "the shipped file has {from:?}");
        t = t.replace(from, to);
    }
    t
}

/// A gateway configured for the proxy at `public` (trusting 127.0.0.1 only).
fn gateway_behind(dir: &Path, public: &str) -> Gateway {
    let cfg = dir.join("gateway.toml");
    std::fs::write(&cfg, format!("public_url = \"{public}\"\n[http]\ntrusted_proxies = [\"127.0.0.1\"]\n")).unwrap();
    Gateway::start_with(dir, &["--config", cfg.to_str().unwrap()])
}

/// Logs `user` in through the proxy at `public`, as a browser on that origin would; returns
/// the session cookie (`rgw_session=...`).
async fn login_through(public: &str, user: &str, password: &str) -> String {
    let r = reqwest::Client::new()
        .post(format!("{public}/api/v1/auth/login"))
        .header("origin", public)
        .json(&json!({"username": user, "password": password}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    r.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().to_string()
}

async fn wait_up(url: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    let c = reqwest::Client::new();
    loop {
        if let Ok(r) = c.get(format!("{url}/api/v1/health")).send().await {
            if r.status() == 200 {
                return;
            }
        }
        assert!(Instant::now() < deadline, "the proxy at {url} did not answer within 30 s");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn start_nginx(dir: &Path, port: u16, upstream: &str) -> Proxy {
    let nginx = tool("nginx", "/usr/sbin/nginx");
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/nginx/rig-gateway.conf")).unwrap();
    let upstream = upstream.strip_prefix("http://").unwrap();
    let site = adapt(
        &shipped,
        &[
            ("listen 80;", &format!("listen 127.0.0.1:{port};")),
            ("proxy_pass http://127.0.0.1:8080;", &format!("proxy_pass http://{upstream};")),
            // The gateway sees another Host than the browser's.
            ("proxy_set_header Host $host;", "proxy_set_header Host gateway.internal;"),
        ],
    );
    let d = dir.display();
    std::fs::write(dir.join("site.conf"), site).unwrap();
    std::fs::write(
        dir.join("nginx.conf"),
        format!(
            "daemon off;\nmaster_process off;\npid {d}/nginx.pid;\nerror_log {d}/nginx-error.log warn;\n\
             events {{ worker_connections 512; }}\n\
             http {{\n access_log {d}/nginx-access.log;\n client_body_temp_path {d}/nginx-body;\n\
             proxy_temp_path {d}/nginx-proxy;\n fastcgi_temp_path {d}/nginx-fastcgi;\n uwsgi_temp_path {d}/nginx-uwsgi;\n\
             scgi_temp_path {d}/nginx-scgi;\n include {d}/site.conf;\n}}\n"
        ),
    )
    .unwrap();
    let child = Command::new(nginx)
        .args(["-p", &dir.display().to_string(), "-c", &dir.join("nginx.conf").display().to_string()])
        .stdout(Stdio::null())
        .spawn()
        .expect("start nginx");
    Proxy(child)
}

/// Through nginx, which rewrites Host: without public_url every write from the dashboard
/// was refused ("Origin does not match"); with it the whole dashboard test passes.
#[tokio::test(flavor = "multi_thread")]
async fn the_dashboard_works_through_nginx_that_rewrites_the_host() {
    let dir = temp_dir("nginx");
    let port = free_port();
    let public = format!("http://127.0.0.1:{port}");
    let gw = gateway_behind(&dir, &public);
    let _nginx = start_nginx(&dir, port, &gw.url);
    wait_up(&public).await;

    // A browser's write through the proxy, with the cookie: its Origin is the public one.
    let ada = user_add(&dir, "ada", "student");
    let browser = reqwest::Client::new();
    let cookie = login_through(&public, "ada", &ada).await;
    let r = browser
        .post(format!("{public}/api/v1/auth/calendar-key"))
        .header("origin", &public)
        .header("cookie", &cookie)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "a cookie write from the public origin is the gateway's own");
    let feed: Value = r.json().await.unwrap();
    assert!(feed["url"].as_str().unwrap().starts_with(&format!("{public}/api/v1/calendar.ics?key=")), "{feed}");
    let r = browser
        .post(format!("{public}/api/v1/auth/calendar-key"))
        .header("origin", "http://evil.example")
        .header("cookie", &cookie)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403, "another origin is still refused");
    let (s, link) =
        post(&gw.client(), &format!("{}/api/v1/users", gw.url), &json!({"name": "bea", "role": "student"})).await;
    assert_eq!(s, 201, "{link}");
    assert!(link["login_url"].as_str().unwrap().starts_with(&format!("{public}/api/v1/auth/once?code=")), "{link}");

    // The client's address: the proxy's X-Forwarded-For is believed, a client's own is not.
    let from_127_0_0_2 = reqwest::Client::builder().local_address("127.0.0.2".parse().ok()).build().unwrap();
    let r = from_127_0_0_2
        .post(format!("{public}/api/v1/auth/login"))
        .header("x-forwarded-for", "198.51.100.7")
        .json(&json!({"username": "ada", "password": "not the password"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let (_, log) = get(&gw.client(), &format!("{}/api/v1/audit?limit=20", gw.url)).await;
    let failed = log.as_array().unwrap().iter().find(|e| e["action"] == "login-failed").expect("audited");
    assert_eq!(failed["origin"], "127.0.0.2", "the address nginx saw, not the one the client wrote: {failed}");

    // The whole dashboard, in Chromium, through the proxy.
    let ian = user_add(&dir, "ian", "instructor");
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("browser-nginx");
    let _ = std::fs::remove_dir_all(&out);
    let run = tokio::process::Command::new(venv_python())
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/browser/dashboard.py"))
        .args(["--base", &public, "--student", &format!("ada:{ada}"), "--instructor", &format!("ian:{ian}")])
        .arg("--out")
        .arg(&out)
        .args(["--chromium", &tool("chromium", "/usr/bin/chromium")])
        .output()
        .await
        .expect("run the browser script");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "the dashboard through nginx:\n{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap()).expect("the script's JSON line");
    let (_, irc) = get(&gw.client(), &format!("{}/api/v1/experiments/{}", gw.url, seen["experiments"]["irc"])).await;
    assert_eq!((irc["owner"].as_str(), irc["status"].as_str()), (Some("ada"), Some("succeeded")));
    gw.stop();
}

/// Through Caddy (its own defaults: Host kept, forwarded headers set): a login, a write
/// and live samples over the WebSocket.
#[tokio::test(flavor = "multi_thread")]
async fn a_session_writes_and_streams_through_caddy() {
    use futures::{SinkExt, StreamExt};
    let caddy = tool("caddy", "/usr/bin/caddy");
    let dir = temp_dir("caddy");
    let port = free_port();
    let public = format!("http://127.0.0.1:{port}");
    let gw = gateway_behind(&dir, &public);
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/caddy/Caddyfile")).unwrap();
    let upstream = gw.url.strip_prefix("http://").unwrap();
    // No admin endpoint, no certificates (a loopback address over plain HTTP).
    let file = format!(
        "{{\n\tadmin off\n\tauto_https off\n}}\n{}",
        adapt(&shipped, &[("rig.lab.example.edu {", &format!("{public} {{")), ("127.0.0.1:8080", upstream)])
    );
    std::fs::write(dir.join("Caddyfile"), file).unwrap();
    let _caddy = Proxy(
        Command::new(caddy)
            .args(["run", "--adapter", "caddyfile", "--config"])
            .arg(dir.join("Caddyfile"))
            .env("HOME", &dir)
            .env("XDG_DATA_HOME", dir.join("caddy-data"))
            .env("XDG_CONFIG_HOME", dir.join("caddy-config"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start caddy"),
    );
    wait_up(&public).await;
    let ada = user_add(&dir, "ada", "student");
    let cookie = login_through(&public, "ada", &ada).await;
    let r = reqwest::Client::new()
        .post(format!("{public}/api/v1/experiments"))
        .header("origin", &public)
        .header("cookie", &cookie)
        .json(&json!({"rig": "sim", "duration_s": 1}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 202, "a write from the public origin");
    let ws_url = format!("ws://127.0.0.1:{port}/api/v1/ws");
    let mut req =
        tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(ws_url.as_str()).unwrap();
    req.headers_mut().insert("cookie", cookie.parse().unwrap());
    req.headers_mut().insert("origin", public.parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(req).await.expect("a WebSocket through Caddy");
    ws.send(tokio_tungstenite::tungstenite::Message::Text(
        json!({"op": "subscribe", "rig": "sim", "rate_hz": 10, "format": "json"}).to_string().into(),
    ))
    .await
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut samples = 0;
    while samples == 0 {
        let left = deadline.saturating_duration_since(Instant::now());
        let m = tokio::time::timeout(left, ws.next()).await.expect("live samples within 20 s").unwrap().unwrap();
        if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "samples" {
                samples += 1;
            }
        }
    }
    gw.stop();
}
