//! What the crate's own unit tests share: a whole gateway on a fresh data directory (a real
//! SQLite file, a real simulated rig), with tokens for an admin and a student. The
//! integration tests (`server/tests/`) run the binary instead.

use std::path::PathBuf;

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
        }],
        zenoh: ZenohMode::Off,
        zenoh_prefix: "lab".into(),
        cors_origins: Vec::new(),
        limits: Default::default(),
        storage: Default::default(),
        bookings: Default::default(),
        quotas: Quotas::default(),
        fleet: Default::default(),
        zenoh_security: Default::default(),
    }
}

/// Starts a gateway named after the test (`name`), with an admin token and a student `ana`.
pub(crate) async fn gateway(name: &str) -> TestGateway {
    let dir = TempDir::new(name);
    let state = AppState::start(config(dir.0.clone())).await.expect("gateway starts");
    let admin = state.accounts().create_token("admin", Scopes::all(), None).await.expect("admin token");
    state.accounts().add_user("ana", Role::Student, "ana-password-1").await.expect("student");
    let student = state.accounts().create_token("ana", Scopes::all(), None).await.expect("student token");
    TestGateway { state, admin, student, _dir: dir }
}
