//! Configuration, parsed once into [`Config`]: defaults, then an optional TOML file, then
//! `RIG_GATEWAY_*` environment variables (nested keys with `__`, e.g.
//! `RIG_GATEWAY_LIMITS__HOLD_S`), then command-line flags, merged by figment and validated
//! in one place. Every choice is an enum, so a typo (`pacing = "pacde"`) is an error naming
//! the key and the allowed values, never a silent default.
//!
//! [`Config`] and its parts are here; `args.rs` holds the flags of `serve`, `file.rs` the
//! TOML file's layout (every key of every section), `load.rs` the merge and the
//! validation, and `errors.rs` figment's errors said as the validation says its own.

mod args;
pub mod camera;
mod errors;
mod file;
mod load;
pub mod sso;

use std::net::SocketAddr;
use std::path::PathBuf;

use rt_core::params::Payload;
use serde::{Deserialize, Serialize};

pub use args::{LogFormat, ServeArgs};

/// The example configuration, as shipped in `deploy/gateway.example.toml`: every section and
/// key at its default (`rig-gateway config example`; `load.rs` tests that it is the defaults).
pub const EXAMPLE: &str = include_str!("../../../deploy/gateway.example.toml");

/// What drives a rig's arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RigKind {
    /// The simulated arm (rt-core's plant).
    #[default]
    Sim,
    /// A real arm behind an I/O node on the network (`node = "HOST:PORT"`).
    Udp,
    /// A real arm behind an I/O node on a serial line (`device = "/dev/ttyACM0"`).
    Serial,
}

impl RigKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Udp => "udp",
            Self::Serial => "serial",
        }
    }

    /// A real arm (realtime experiments only).
    pub fn is_hardware(self) -> bool {
        self != Self::Sim
    }
}

/// Where a real rig's I/O node is.
#[derive(Debug, Clone, PartialEq)]
pub enum NodeLink {
    Udp(SocketAddr),
    Serial(PathBuf),
}

/// A real rig's link and calibration (`[[rigs]]` of kind "udp" or "serial").
#[derive(Debug, Clone, PartialEq)]
pub struct HwRigConfig {
    pub link: NodeLink,
    pub calibration: hw::Calibration,
    /// The protocol's checks; only the silence limit and the applied-voltage tolerance can
    /// be set (for rehearsals on a host that is not real-time).
    pub limits: hw::proto::link::Limits,
}

/// How a simulated rig paces its realtime jobs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RigPacing {
    /// 500 Hz, like the real arm.
    #[default]
    Paced,
    /// As fast as the CPU allows, still through the loop (live replays and tests).
    Unpaced,
}

/// One rig of the gateway.
#[derive(Debug, Clone, PartialEq)]
pub struct RigConfig {
    pub id: String,
    pub kind: RigKind,
    pub payload: Payload,
    pub pacing: RigPacing,
    /// For kinds "udp" and "serial".
    pub hw: Option<HwRigConfig>,
    /// Pin the rig's loop thread to this CPU (`cpu = N`; an isolated core, see `check-rt`);
    /// None: the OS chooses.
    pub cpu: Option<usize>,
    /// Microseconds before each tick the pinned loop wakes and spins to the deadline, 0-500
    /// (`spin_us`; default 100 with `cpu`, 0 without; rt-core's `SpinClock`).
    pub spin_us: u32,
    /// The rig's camera (`camera = ...`; a simulated rig's is synthetic unless "none").
    pub camera: Option<camera::CameraConfig>,
}

/// How to join the Zenoh network.
#[derive(Debug, Clone, PartialEq)]
pub enum ZenohMode {
    /// Peer, listening on these endpoints.
    Listen(Vec<String>),
    /// Client of a router at these endpoints.
    Connect(Vec<String>),
    /// No Zenoh at all.
    Off,
}

/// What the gateway publishes on Zenoh (`zenoh_telemetry`). Zenoh has no per-subscriber
/// filter: whatever is published reaches every participant of the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohTelemetry {
    /// Every run's samples and events (a lab's own loopback or trusted back end).
    All,
    /// The idle arm's samples and the rigs' state only; experiments are private to the
    /// WebSocket, which filters per viewer. The default when the gateway listens beyond
    /// loopback.
    Idle,
}

/// How the gateway proves itself to a secured Zenoh network (`[zenoh_security]`): the
/// router's user/password authentication and TLS (`tls/HOST:PORT` endpoints; with a
/// certificate and key, mutual TLS). Zenoh's own features; the router's access control then
/// decides what this user may publish (docker/router-secure.json5).
#[derive(Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSecurity {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub password: Option<String>,
    /// PEM file of the CA that signed the router's (or the peers') certificate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root_ca: Option<PathBuf>,
    /// PEM certificate and key of this gateway: its TLS listener in peer mode, its client
    /// certificate (mutual TLS) in client mode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub private_key: Option<PathBuf>,
}

impl std::fmt::Debug for ZenohSecurity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohSecurity")
            .field("user", &self.user)
            .field("password", &self.password.as_ref().map(|_| "(set)"))
            .field("root_ca", &self.root_ca)
            .field("certificate", &self.certificate)
            .field("private_key", &self.private_key)
            .finish()
    }
}

/// This gateway in a fleet of gateways (`fleet/`).
#[derive(Clone, PartialEq, Eq, Default)]
pub struct FleetConfig {
    /// List the network's rigs and forward to them.
    pub enabled: bool,
    pub name: String,
    /// The shared secret; None: this gateway neither forwards nor accepts forwarded requests.
    pub credential: Option<String>,
}

impl std::fmt::Debug for FleetConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetConfig")
            .field("enabled", &self.enabled)
            .field("name", &self.name)
            .field("credential", &self.credential.as_ref().map(|_| "(set)"))
            .finish()
    }
}

/// Per-student submission quotas (`[quotas]`, enforced by `jobs/quota.rs`); None: no limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Quotas {
    pub max_live_jobs: Option<u64>,
    pub jobs_per_hour: Option<u64>,
    /// Analyses and replays a student may run an hour (`jobs/heavy.rs`).
    pub analyses_per_hour: Option<u64>,
}

impl Default for Quotas {
    fn default() -> Self {
        Self { max_live_jobs: Some(10), jobs_per_hour: Some(300), analyses_per_hour: Some(600) }
    }
}

/// An address or a network (`10.0.0.0/8`, `::1`) in `[http] trusted_proxies`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IpNet {
    addr: std::net::IpAddr,
    prefix: u8,
}

impl IpNet {
    /// `ADDR` or `ADDR/PREFIX`; an error says what was wrong.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (a, p) = match s.split_once('/') {
            Some((a, p)) => (a, Some(p)),
            None => (s, None),
        };
        let addr: std::net::IpAddr = a.trim().parse().map_err(|_| format!("not an IP address: {a:?}"))?;
        let max = if addr.is_ipv4() { 32 } else { 128 };
        let prefix = match p {
            None => max,
            Some(p) => p
                .trim()
                .parse::<u8>()
                .ok()
                .filter(|p| *p <= max)
                .ok_or_else(|| format!("prefix must be in [0, {max}], got {p:?}"))?,
        };
        Ok(Self { addr, prefix })
    }

    /// Whether `ip` is in this network (an IPv4-mapped IPv6 address counts as IPv4).
    pub fn contains(&self, ip: std::net::IpAddr) -> bool {
        use std::net::IpAddr::{V4, V6};
        let ip = match ip {
            V6(v6) => v6.to_ipv4_mapped().map_or(V6(v6), V4),
            v4 => v4,
        };
        let (a, b, bits) = match (self.addr, ip) {
            (V4(a), V4(b)) => (u128::from(u32::from(a)), u128::from(u32::from(b)), 32),
            (V6(a), V6(b)) => (u128::from(a), u128::from(b), 128),
            _ => return false,
        };
        let shift = bits - u32::from(self.prefix);
        shift >= bits || (a >> shift) == (b >> shift)
    }
}

impl std::fmt::Display for IpNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.addr, self.prefix)
    }
}

/// How the HTTP side guards itself (`[http]`): whose forwarded headers it believes, how
/// long a client may take, how many connections it may hold, how many password hashes run
/// at once. ARCHITECTURE.md, "Security model".
#[derive(Debug, Clone, PartialEq)]
pub struct HttpLimits {
    /// Proxies whose `X-Forwarded-For` and `X-Forwarded-Proto` are believed; from anyone
    /// else those headers are ignored. None by default.
    pub trusted_proxies: Vec<IpNet>,
    /// A request's headers must arrive within this, and an idle keep-alive connection is
    /// closed after it (default 10 s).
    pub header_timeout: std::time::Duration,
    /// Longest silence between two pieces of a request body (default 10 s).
    pub body_timeout: std::time::Duration,
    /// Connections held at once, in total (default 4096) and per client address (default
    /// 256: a class behind one NAT, each browser with a few connections and a WebSocket; a
    /// trusted proxy counts in the total only).
    pub max_connections: usize,
    pub max_connections_per_address: usize,
    /// Password checks (Argon2id, 19 MiB each) running at once; more wait (default 2).
    pub max_concurrent_logins: usize,
}

impl Default for HttpLimits {
    fn default() -> Self {
        Self {
            trusted_proxies: Vec::new(),
            header_timeout: std::time::Duration::from_secs(10),
            body_timeout: std::time::Duration::from_secs(10),
            max_connections: 4096,
            max_connections_per_address: 256,
            max_concurrent_logins: 2,
        }
    }
}

/// The whole configuration of a serving gateway.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub listen: SocketAddr,
    pub data_dir: PathBuf,
    pub workers: usize,
    /// How much nicer than the gateway the batch simulations run, 0-19 (`jobs/sim_thread.rs`).
    pub batch_nice: i32,
    pub max_body_bytes: usize,
    pub rt_priority: Option<i32>,
    pub heartbeat_ms: u64,
    pub rigs: Vec<RigConfig>,
    pub zenoh: ZenohMode,
    pub zenoh_prefix: String,
    /// Origins (besides the gateway's own) whose pages may use a session cookie to write and
    /// open WebSockets, e.g. `https://lab.example.edu`; none by default.
    pub cors_origins: Vec<String>,
    /// Safety limits of every rig's loop (TOML `[limits]`).
    pub limits: rt_core::rt::SafetyLimits,
    /// How the store guards its disk (TOML `[storage]`).
    pub storage: crate::store::StoreOptions,
    /// How realtime runs' video is kept (`[storage] camera_*`).
    pub camera_record: camera::RecordPolicy,
    /// The booking policy (TOML `[bookings]`).
    pub bookings: crate::booking::Policy,
    /// Per-student submission quotas (TOML `[quotas]`).
    pub quotas: Quotas,
    /// The fleet (`--fleet`, TOML `[fleet]`).
    pub fleet: FleetConfig,
    /// Credentials for a secured Zenoh network (TOML `[zenoh_security]`).
    pub zenoh_security: ZenohSecurity,
    /// Timeouts, connection caps, trusted proxies (TOML `[http]`).
    pub http: HttpLimits,
    /// What goes out on Zenoh (`zenoh_telemetry`; default by [`Config::zenoh_private`]).
    pub zenoh_telemetry: Option<ZenohTelemetry>,
    /// The origin students reach the gateway at through a reverse proxy
    /// (`https://rig.lab.example.edu`, no path, no trailing slash): the start of every link
    /// the gateway prints or returns, and an origin whose browser writes are the gateway's
    /// own. None: each request's own `Host`.
    pub public_url: Option<String>,
    /// The university's OpenID provider (TOML `[sso]`); None: local accounts only.
    pub sso: Option<sso::SsoConfig>,
    /// Whether users may log in with a local password (`[sso] password_login`).
    pub password_login: bool,
}

/// Checks a `public_url`: `http://` or `https://`, a host and an optional port, nothing
/// after (the dashboard's pages call `/api/...` at the root of their host). Returns it
/// without a trailing slash.
pub fn parse_public_url(u: &str) -> Result<String, String> {
    let bad = |why: &str| Err(format!("public_url: {why}, e.g. \"https://rig.lab.example.edu\", got {u:?}"));
    let Some((scheme, rest)) = u.split_once("://") else { return bad("must start with http:// or https://") };
    if scheme != "http" && scheme != "https" {
        return bad("must start with http:// or https://");
    }
    let host = rest.strip_suffix('/').unwrap_or(rest);
    if host.is_empty() {
        return bad("needs a host");
    }
    if host.contains(['/', '?', '#', '@', ' ']) {
        return bad("must be the gateway's origin alone (the gateway is served at the root of its host: no path, query or user)");
    }
    Ok(format!("{scheme}://{host}"))
}

impl Config {
    /// Whether experiments stay off Zenoh: as `zenoh_telemetry` says, else whenever the
    /// gateway itself exposes Zenoh beyond this machine (a listener not on loopback). A
    /// router's network (`zenoh_connect`) is the lab's chosen back end, its access control
    /// deciding who may subscribe (docker/router-secure.json5): everything is published
    /// there unless `zenoh_telemetry = "idle"`.
    pub fn zenoh_private(&self) -> bool {
        match self.zenoh_telemetry {
            Some(t) => t == ZenohTelemetry::Idle,
            None => match &self.zenoh {
                ZenohMode::Off | ZenohMode::Connect(_) => false,
                ZenohMode::Listen(eps) => !eps.iter().all(|e| {
                    let host = e.split_once('/').map_or("", |x| x.1);
                    host.starts_with("127.") || host.starts_with("[::1]") || host.starts_with("localhost:")
                }),
            },
        }
    }
}

/// A configuration problem, named precisely.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config file {0}: no such file")]
    Missing(PathBuf),
    /// A value of the wrong type, an unknown key or variant: said by `errors.rs`.
    #[error("{}", errors::describe(.0))]
    Parse(Box<figment::Error>),
    #[error("{0}")]
    Invalid(String),
}
