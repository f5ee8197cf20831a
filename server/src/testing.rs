//! What the crate's own unit tests share: a whole gateway on a fresh data directory (a real
//! SQLite file, a real simulated rig), with tokens for an admin and a student. The
//! integration tests (`server/tests/`) run the binary instead.

use std::path::PathBuf;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use serde_json::Value;
use tower::ServiceExt;

use crate::auth::{Role, Scopes};
use crate::config::{Config, Quotas, RigConfig, RigKind, RigPacing, ZenohMode};
use crate::state::AppState;

/// A fresh data directory for one test (`name`), removed when dropped.
#[derive(Debug)]
pub(crate) struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("rig-gw-unit-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        Self(d)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A running gateway for one test, removed with its directory when dropped.
#[derive(Debug)]
pub(crate) struct TestGateway {
    pub state: AppState,
    pub admin: String,
    pub student: String,
    _dir: TempDir,
}

/// The configuration of a test gateway in `dir`: one paced simulated rig `sim`, Zenoh off.
pub(crate) fn config(dir: PathBuf) -> Config {
    Config {
        listen: "127.0.0.1:0".parse().expect("loopback"),
        data_dir: dir,
        workers: 2,
        batch_nice: 3,
        max_body_bytes: 65536,
        rt_priority: None,
        heartbeat_ms: 1000,
        rigs: vec![RigConfig {
            id: "sim".into(),
            kind: RigKind::Sim,
            payload: Default::default(),
            pacing: RigPacing::Paced,
            hw: None,
            cpu: None,
            spin_us: 0,
            camera: None,
        }],
        zenoh: ZenohMode::Off,
        zenoh_prefix: "lab".into(),
        cors_origins: Vec::new(),
        limits: Default::default(),
        storage: Default::default(),
        camera_record: Default::default(),
        bookings: Default::default(),
        quotas: Quotas::default(),
        fleet: Default::default(),
        zenoh_security: Default::default(),
        http: Default::default(),
        zenoh_telemetry: None,
        public_url: None,
        sso: None,
        password_login: true,
    }
}

/// Starts a gateway named after the test (`name`), with an admin token and a student `ana`.
pub(crate) async fn gateway(name: &str) -> TestGateway {
    gateway_with(name, |_| {}).await
}

/// [`gateway`], its configuration changed by `change` first.
pub(crate) async fn gateway_with(name: &str, change: impl FnOnce(&mut Config)) -> TestGateway {
    let dir = TempDir::new(name);
    let mut cfg = config(dir.0.clone());
    change(&mut cfg);
    let state = AppState::start(cfg).await.expect("gateway starts");
    let admin = state.accounts().create_token("admin", Scopes::all(), None).await.expect("admin token");
    state.accounts().add_user("ana", Role::Student, "ana-password-1").await.expect("student");
    let student = state.accounts().create_token("ana", Scopes::all(), None).await.expect("student token");
    TestGateway { state, admin, student, _dir: dir }
}

/// One request through `http::app(state)`: its status, content type and JSON body (null if
/// it has none).
pub(crate) async fn call(state: &AppState, req: Request<Body>) -> (StatusCode, String, Value) {
    let res = crate::http::app(state.clone()).oneshot(req).await.expect("infallible");
    let status = res.status();
    let ctype = res.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    let bytes = axum::body::to_bytes(res.into_body(), 1 << 24).await.expect("body");
    (status, ctype, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
}

/// A GET, with a bearer token if given.
pub(crate) fn get(path: &str, token: Option<&str>) -> Request<Body> {
    let mut b = Request::get(path);
    if let Some(t) = token {
        b = b.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    b.body(Body::empty()).expect("request")
}

/// Polls `f` until it gives a value, for at most `secs` seconds (every 10 ms).
pub(crate) async fn until<T, F, Fut>(what: &str, secs: u64, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(secs);
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(tokio::time::Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
}

/// A POST of JSON with a bearer token.
pub(crate) fn post(path: &str, token: &str, body: Value) -> Request<Body> {
    Request::post(path)
        .header(header::AUTHORIZATION, format!("Bearer {token}"))
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body.to_string()))
        .expect("request")
}
