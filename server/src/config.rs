//! Configuration, parsed once into [`Config`]: defaults, then an optional TOML file, then
//! `RIG_GATEWAY_*` environment variables (nested keys with `__`, e.g.
//! `RIG_GATEWAY_LIMITS__HOLD_S`), then command-line flags, merged by figment and validated
//! in one place. Every choice is an enum, so a typo (`pacing = "pacde"`) is an error naming
//! the key and the allowed values, never a silent default.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;
use figment::providers::{Env, Format, Serialized, Toml};
use figment::Figment;
use rt_core::params::Payload;
use serde::{Deserialize, Serialize};

/// Flags of `serve`. Each also reads `RIG_GATEWAY_<NAME>`; nested keys of the TOML file
/// come from `RIG_GATEWAY_<SECTION>__<KEY>` (e.g. `RIG_GATEWAY_LIMITS__HOLD_S=0.3`).
#[derive(Debug, Clone, Default, Args)]
pub struct ServeArgs {
    /// Address to listen on [default: 127.0.0.1:8080].
    #[arg(long, env = "RIG_GATEWAY_LISTEN")]
    pub listen: Option<SocketAddr>,
    /// Directory of the SQLite database [default: ./data].
    #[arg(long, env = "RIG_GATEWAY_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// Optional TOML file with the same keys (listen, data_dir, workers, max_body_bytes,
    /// rt_priority, heartbeat_ms, zenoh_listen, zenoh_connect, zenoh_prefix; [[rigs]] with
    /// id, kind = "sim" | "udp" | "serial", payload_kg, pacing = "paced" | "unpaced", and for
    /// a real rig node = "HOST:PORT" (udp) or device = PATH (serial), encoder_counts_per_rev,
    /// gauge_nm_per_code, gauge_offset_code, silence_ms, applied_tolerance_mv; [limits] with
    /// joint_limit_rad, gamma_limit_nm, velocity_limit_rad_s, max_overrun_streak, hold_s,
    /// ramp_s, hold_v_max; [storage] with min_free_mb, reserve_mb, retention_days,
    /// quota_mb_per_owner). Precedence: flags, then
    /// environment, then this file, then defaults.
    #[arg(long, env = "RIG_GATEWAY_CONFIG")]
    pub config: Option<PathBuf>,
    /// Worker threads for batch simulations, 1-256 [default: the machine's cores].
    #[arg(long, env = "RIG_GATEWAY_WORKERS")]
    pub workers: Option<usize>,
    /// Largest accepted request body in bytes, 1024-16777216 [default: 65536].
    #[arg(long, env = "RIG_GATEWAY_MAX_BODY_BYTES")]
    pub max_body_bytes: Option<usize>,
    /// SCHED_FIFO priority of the rigs' loop threads, 1-99; 0 disables real-time scheduling
    /// [default: 50].
    #[arg(long, env = "RIG_GATEWAY_RT_PRIORITY")]
    pub rt_priority: Option<i32>,
    /// The loop stops the arm if the server's heartbeat is older than this, ms, 100-60000
    /// [default: 1000].
    #[arg(long, env = "RIG_GATEWAY_HEARTBEAT_MS")]
    pub heartbeat_ms: Option<u64>,
    /// Zenoh peer mode: listen on this endpoint [default: tcp/127.0.0.1:7447]; "off" disables Zenoh.
    #[arg(long, env = "RIG_GATEWAY_ZENOH_LISTEN", conflicts_with = "zenoh_connect")]
    pub zenoh_listen: Option<String>,
    /// Zenoh client mode: connect to a zenohd router at this endpoint (e.g. tcp/127.0.0.1:7447).
    /// The gateway does not wait for it: Zenoh comes up when the router answers.
    #[arg(long, env = "RIG_GATEWAY_ZENOH_CONNECT")]
    pub zenoh_connect: Option<String>,
    /// Prefix of every Zenoh key [default: lab].
    #[arg(long, env = "RIG_GATEWAY_ZENOH_PREFIX")]
    pub zenoh_prefix: Option<String>,
    /// List every rig of the Zenoh network in /api/v1/rigs and forward requests for other
    /// gateways' rigs to them (needs Zenoh and `[fleet] credential`).
    #[arg(long, env = "RIG_GATEWAY_FLEET")]
    pub fleet: bool,
}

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
}

impl Default for Quotas {
    fn default() -> Self {
        Self { max_live_jobs: Some(10), jobs_per_hour: Some(300) }
    }
}

/// The whole configuration of a serving gateway.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub listen: SocketAddr,
    pub data_dir: PathBuf,
    pub workers: usize,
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
    /// The booking policy (TOML `[bookings]`).
    pub bookings: crate::booking::Policy,
    /// Per-student submission quotas (TOML `[quotas]`).
    pub quotas: Quotas,
    /// The fleet (`--fleet`, TOML `[fleet]`).
    pub fleet: FleetConfig,
    /// Credentials for a secured Zenoh network (TOML `[zenoh_security]`).
    pub zenoh_security: ZenohSecurity,
}

/// `[bookings]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileBookings {
    /// Shortest and longest slot a student may book, seconds (defaults 60 and 7200).
    min_slot_s: Option<u64>,
    max_slot_s: Option<u64>,
    /// How far ahead a student may book, days (default 14).
    horizon_days: Option<u64>,
    /// Upcoming slots a student may hold (default 10).
    max_upcoming: Option<u64>,
    /// Slots a student may book per week (default: no limit).
    max_per_week: Option<u64>,
    /// Seconds before a slot's end at which its holder is warned (default [300, 60]).
    warn_before_s: Option<Vec<u64>>,
}

/// `[quotas]`; every key optional; 0 turns a limit off.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileQuotas {
    /// Experiments a student may have queued or running at once (default 10).
    max_live_jobs: Option<u64>,
    /// Experiments a student may submit per hour (default 300).
    jobs_per_hour: Option<u64>,
}

/// `[limits]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileLimits {
    joint_limit_rad: Option<f64>,
    gamma_limit_nm: Option<f64>,
    velocity_limit_rad_s: Option<f64>,
    max_overrun_streak: Option<u64>,
    hold_s: Option<f64>,
    ramp_s: Option<f64>,
    hold_v_max: Option<f64>,
}

/// Megabytes in the `[storage]` keys: 10^6 bytes, as the gateway's messages print them.
const MB: u64 = 1_000_000;

/// `[storage]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileStorage {
    /// New records are refused (507) when they would leave less than this free, MB.
    min_free_mb: Option<u64>,
    /// Reserve file released at the first "disk full" so records can still be closed, MB.
    reserve_mb: Option<u64>,
    /// Test hook: while this file exists and holds `full`, `io`, `read_only` or `busy`,
    /// every write fails with that fault.
    fault_injection_file: Option<PathBuf>,
    /// Remove the samples of experiments finished more than this many days ago (records and
    /// metrics stay), 1-36500; unset keeps everything.
    retention_days: Option<u32>,
    /// Largest storage one owner's records may take, MB; unset is unlimited.
    quota_mb_per_owner: Option<u64>,
}

/// The merged layers, before defaults and validation. The key names are the TOML file's.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Layers {
    #[serde(skip_serializing_if = "Option::is_none")]
    listen: Option<SocketAddr>,
    #[serde(skip_serializing_if = "Option::is_none")]
    data_dir: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    workers: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_body_bytes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rt_priority: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    heartbeat_ms: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rigs: Option<Vec<FileRig>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    zenoh_listen: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    zenoh_connect: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    zenoh_prefix: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    limits: Option<FileLimits>,
    #[serde(skip_serializing_if = "Option::is_none")]
    storage: Option<FileStorage>,
    #[serde(skip_serializing_if = "Option::is_none")]
    cors_origins: Option<Vec<String>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bookings: Option<FileBookings>,
    #[serde(skip_serializing_if = "Option::is_none")]
    quotas: Option<FileQuotas>,
    #[serde(skip_serializing_if = "Option::is_none")]
    fleet: Option<FileFleet>,
    #[serde(skip_serializing_if = "Option::is_none")]
    zenoh_security: Option<ZenohSecurity>,
}

/// `[fleet]`.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileFleet {
    /// `--fleet`.
    #[serde(skip_serializing_if = "Option::is_none")]
    enabled: Option<bool>,
    /// This gateway's name in the fleet (default: the first rig's id).
    #[serde(skip_serializing_if = "Option::is_none")]
    name: Option<String>,
    /// The secret every gateway of the fleet shares (forwarded requests are signed with it).
    #[serde(skip_serializing_if = "Option::is_none")]
    credential: Option<String>,
}

/// Top-level keys, the only environment variables the config layer reads.
const KEYS: [&str; 17] = [
    "listen",
    "data_dir",
    "workers",
    "max_body_bytes",
    "rt_priority",
    "heartbeat_ms",
    "rigs",
    "zenoh_listen",
    "zenoh_connect",
    "zenoh_prefix",
    "limits",
    "storage",
    "cors_origins",
    "bookings",
    "quotas",
    "fleet",
    "zenoh_security",
];

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRig {
    id: String,
    #[serde(default)]
    kind: RigKind,
    #[serde(default)]
    payload_kg: f64,
    #[serde(default)]
    pacing: RigPacing,
    #[serde(skip_serializing_if = "Option::is_none")]
    node: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    device: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    encoder_counts_per_rev: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gauge_nm_per_code: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gauge_offset_code: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    silence_ms: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    applied_tolerance_mv: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    cpu: Option<usize>,
}

impl FileRig {
    /// The link and calibration of a real rig; an error names the key (`rigs[i].` is added
    /// by the caller).
    fn hw(&self) -> Result<Option<HwRigConfig>, String> {
        let hw_keys = [
            ("node", self.node.is_some()),
            ("device", self.device.is_some()),
            ("encoder_counts_per_rev", self.encoder_counts_per_rev.is_some()),
            ("gauge_nm_per_code", self.gauge_nm_per_code.is_some()),
            ("gauge_offset_code", self.gauge_offset_code.is_some()),
            ("silence_ms", self.silence_ms.is_some()),
            ("applied_tolerance_mv", self.applied_tolerance_mv.is_some()),
        ];
        let link = match self.kind {
            RigKind::Sim => {
                if let Some((k, _)) = hw_keys.iter().find(|(_, set)| *set) {
                    return Err(format!("{k}: only for a real rig (kind = \"udp\" or \"serial\")"));
                }
                return Ok(None);
            }
            RigKind::Udp => {
                if self.device.is_some() {
                    return Err("device: only for kind = \"serial\" (a udp rig has node = \"HOST:PORT\")".into());
                }
                let node = self
                    .node
                    .as_deref()
                    .ok_or("node: a udp rig needs the I/O node's address, e.g. \"192.168.10.2:9100\"")?;
                let addr = std::net::ToSocketAddrs::to_socket_addrs(node)
                    .ok()
                    .and_then(|mut a| a.next())
                    .ok_or_else(|| format!("node: must be HOST:PORT, got {node:?}"))?;
                NodeLink::Udp(addr)
            }
            RigKind::Serial => {
                if self.node.is_some() {
                    return Err("node: only for kind = \"udp\" (a serial rig has device = \"/dev/ttyACM0\")".into());
                }
                let dev = self.device.clone().ok_or("device: a serial rig needs its device, e.g. \"/dev/ttyACM0\"")?;
                NodeLink::Serial(dev)
            }
        };
        let d = hw::Calibration::default();
        let calibration = hw::Calibration {
            encoder_counts_per_rev: self.encoder_counts_per_rev.unwrap_or(d.encoder_counts_per_rev),
            gauge_nm_per_code: self.gauge_nm_per_code.unwrap_or(d.gauge_nm_per_code),
            gauge_offset_code: self.gauge_offset_code.unwrap_or(d.gauge_offset_code),
        };
        calibration.validate()?;
        let dl = hw::proto::link::Limits::default();
        let silence_ms = self.silence_ms.unwrap_or(dl.silence_us / 1000);
        if !(10..=1000).contains(&silence_ms) {
            return Err(format!("silence_ms: must be in [10, 1000], got {silence_ms}"));
        }
        let tol = self.applied_tolerance_mv.unwrap_or(dl.applied_tolerance_mv);
        if !(1..=2000).contains(&tol) {
            return Err(format!("applied_tolerance_mv: must be in [1, 2000], got {tol}"));
        }
        let limits = hw::proto::link::Limits { silence_us: silence_ms * 1000, applied_tolerance_mv: tol, ..dl };
        Ok(Some(HwRigConfig { link, calibration, limits }))
    }
}

/// A configuration problem, named precisely.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config file {0}: no such file")]
    Missing(PathBuf),
    #[error("configuration: {0}")]
    Parse(Box<figment::Error>),
    #[error("{0}")]
    Invalid(String),
}

impl Layers {
    fn from_args(a: &ServeArgs) -> Self {
        Self {
            listen: a.listen,
            data_dir: a.data_dir.clone(),
            workers: a.workers,
            max_body_bytes: a.max_body_bytes,
            rt_priority: a.rt_priority,
            heartbeat_ms: a.heartbeat_ms,
            zenoh_listen: a.zenoh_listen.clone(),
            zenoh_connect: a.zenoh_connect.clone(),
            zenoh_prefix: a.zenoh_prefix.clone(),
            fleet: a.fleet.then(|| FileFleet { enabled: Some(true), ..FileFleet::default() }),
            ..Self::default()
        }
    }
}

impl Config {
    /// Merges flags over the environment over the TOML file over defaults, and validates.
    pub fn load(args: &ServeArgs) -> Result<Self, ConfigError> {
        let mut fig = Figment::new();
        if let Some(p) = &args.config {
            if !p.is_file() {
                return Err(ConfigError::Missing(p.clone()));
            }
            fig = fig.merge(Toml::file_exact(p));
        }
        let env = Env::prefixed("RIG_GATEWAY_").split("__").filter(|k| {
            let top = k.as_str().split('.').next().unwrap_or("");
            KEYS.iter().any(|x| x.eq_ignore_ascii_case(top))
        });
        let layers: Layers = fig
            .merge(env)
            .merge(Serialized::defaults(Layers::from_args(args)))
            .extract()
            .map_err(|e| ConfigError::Parse(Box::new(e)))?;
        Self::from_layers(layers)
    }

    fn from_layers(l: Layers) -> Result<Self, ConfigError> {
        let workers_default = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
        let rigs = match l.rigs {
            Some(rs) => {
                let mut out = Vec::with_capacity(rs.len());
                for (i, r) in rs.into_iter().enumerate() {
                    let hw = r.hw().map_err(|e| ConfigError::Invalid(format!("rigs[{i}].{e}")))?;
                    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
                    if let Some(c) = r.cpu.filter(|c| *c >= cpus) {
                        return Err(ConfigError::Invalid(format!(
                            "rigs[{i}].cpu: must be a CPU of this machine, 0..={}, got {c}",
                            cpus - 1
                        )));
                    }
                    out.push(RigConfig {
                        id: r.id,
                        kind: r.kind,
                        payload: Payload::new(r.payload_kg),
                        pacing: r.pacing,
                        hw,
                        cpu: r.cpu,
                    });
                }
                out
            }
            None => vec![RigConfig {
                id: "sim".into(),
                kind: RigKind::Sim,
                payload: Payload::default(),
                pacing: RigPacing::Paced,
                hw: None,
                cpu: None,
            }],
        };
        let prio = l.rt_priority.unwrap_or(50);
        let zenoh = match (l.zenoh_connect, l.zenoh_listen) {
            (Some(c), None) => ZenohMode::Connect(vec![c]),
            (Some(_), Some(_)) => {
                return Err(ConfigError::Invalid("zenoh_listen and zenoh_connect: give one or the other".into()))
            }
            (None, Some(l)) if l == "off" => ZenohMode::Off,
            (None, Some(l)) => ZenohMode::Listen(vec![l]),
            (None, None) => ZenohMode::Listen(vec!["tcp/127.0.0.1:7447".into()]),
        };
        let d = rt_core::rt::SafetyLimits::default();
        let f = l.limits.unwrap_or_default();
        let sd = crate::store::StoreOptions::default();
        let st = l.storage.unwrap_or_default();
        if let Some(d) = st.retention_days {
            if !(1..=36_500).contains(&d) {
                return Err(ConfigError::Invalid(format!("storage.retention_days: must be in [1, 36500], got {d}")));
            }
        }
        for (name, v) in [
            ("storage.min_free_mb", st.min_free_mb),
            ("storage.reserve_mb", st.reserve_mb),
            ("storage.quota_mb_per_owner", st.quota_mb_per_owner),
        ] {
            if let Some(v) = v {
                if v > 1_048_576 {
                    return Err(ConfigError::Invalid(format!("{name}: must be in [0, 1048576], got {v}")));
                }
            }
        }
        let storage = crate::store::StoreOptions {
            min_free_bytes: st.min_free_mb.map_or(sd.min_free_bytes, |m| m * MB),
            reserve_bytes: st.reserve_mb.map_or(sd.reserve_bytes, |m| m * MB),
            fault_injection_file: st.fault_injection_file,
            retention_days: st.retention_days,
            quota_bytes_per_owner: st.quota_mb_per_owner.map(|m| m * MB),
        };
        let bd = crate::booking::Policy::default();
        let fb = l.bookings.unwrap_or_default();
        let mut warn = fb.warn_before_s.unwrap_or_else(|| bd.warn_before_s.clone());
        warn.sort_unstable_by(|a, b| b.cmp(a));
        warn.dedup();
        let bookings = crate::booking::Policy {
            min_slot_s: fb.min_slot_s.unwrap_or(bd.min_slot_s),
            max_slot_s: fb.max_slot_s.unwrap_or(bd.max_slot_s),
            horizon_days: fb.horizon_days.unwrap_or(bd.horizon_days),
            max_upcoming: fb.max_upcoming.unwrap_or(bd.max_upcoming),
            max_per_week: fb.max_per_week.or(bd.max_per_week),
            warn_before_s: warn,
            grace_s: bd.grace_s,
        };
        let qd = Quotas::default();
        let fq = l.quotas.unwrap_or_default();
        let quotas = Quotas {
            max_live_jobs: fq.max_live_jobs.map_or(qd.max_live_jobs, |v| (v > 0).then_some(v)),
            jobs_per_hour: fq.jobs_per_hour.map_or(qd.jobs_per_hour, |v| (v > 0).then_some(v)),
        };
        let ff = l.fleet.unwrap_or_default();
        let fleet = FleetConfig {
            enabled: ff.enabled.unwrap_or(false),
            name: ff.name.unwrap_or_else(|| rigs.first().map_or_else(|| "gateway".into(), |r| r.id.clone())),
            credential: ff.credential.filter(|c| !c.is_empty()),
        };
        let cfg = Self {
            fleet,
            zenoh_security: l.zenoh_security.unwrap_or_default(),
            listen: l.listen.unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 8080))),
            data_dir: l.data_dir.unwrap_or_else(|| PathBuf::from("./data")),
            workers: l.workers.unwrap_or(workers_default),
            max_body_bytes: l.max_body_bytes.unwrap_or(64 * 1024),
            rt_priority: (prio != 0).then_some(prio),
            heartbeat_ms: l.heartbeat_ms.unwrap_or(1000),
            rigs,
            zenoh,
            zenoh_prefix: l.zenoh_prefix.unwrap_or_else(|| "lab".into()),
            cors_origins: l.cors_origins.unwrap_or_default(),
            limits: rt_core::rt::SafetyLimits {
                joint_limit_rad: f.joint_limit_rad.unwrap_or(d.joint_limit_rad),
                gamma_limit_nm: f.gamma_limit_nm.unwrap_or(d.gamma_limit_nm),
                velocity_limit_rad_s: f.velocity_limit_rad_s.unwrap_or(d.velocity_limit_rad_s),
                max_overrun_streak: f.max_overrun_streak.unwrap_or(d.max_overrun_streak),
                hold_s: f.hold_s.unwrap_or(d.hold_s),
                ramp_s: f.ramp_s.unwrap_or(d.ramp_s),
                hold_v_max: f.hold_v_max.unwrap_or(d.hold_v_max),
                ..d
            },
            storage,
            bookings,
            quotas,
        };
        cfg.validate()?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let z = &self.zenoh_security;
        if z.user.is_some() != z.password.is_some() {
            return bad("zenoh_security: give both user and password, or neither".into());
        }
        if z.certificate.is_some() != z.private_key.is_some() {
            return bad("zenoh_security: give both certificate and private_key, or neither".into());
        }
        for (k, p) in [("root_ca", &z.root_ca), ("certificate", &z.certificate), ("private_key", &z.private_key)] {
            if let Some(p) = p.as_ref().filter(|p| !p.is_file()) {
                return bad(format!("zenoh_security.{k}: no such file {}", p.display()));
            }
        }
        if self.fleet.enabled && self.zenoh == ZenohMode::Off {
            return bad("fleet: a fleet needs Zenoh (zenoh_connect to the router, or zenoh_listen)".into());
        }
        if !self.fleet.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            || self.fleet.name.is_empty()
        {
            return bad(format!("fleet.name: letters, digits, - and _ only, got {:?}", self.fleet.name));
        }
        if !(1..=256).contains(&self.workers) {
            return bad(format!("workers: must be in [1, 256], got {}", self.workers));
        }
        if !(1024..=16 * 1024 * 1024).contains(&self.max_body_bytes) {
            return bad(format!("max_body_bytes: must be in [1024, 16777216], got {}", self.max_body_bytes));
        }
        if let Some(p) = self.rt_priority {
            if !(1..=99).contains(&p) {
                return bad(format!("rt_priority: must be 0 (off) or in [1, 99], got {p}"));
            }
        }
        if !(100..=60_000).contains(&self.heartbeat_ms) {
            return bad(format!("heartbeat_ms: must be in [100, 60000], got {}", self.heartbeat_ms));
        }
        if let ZenohMode::Listen(eps) | ZenohMode::Connect(eps) = &self.zenoh {
            for e in eps {
                if !(e.starts_with("tcp/") || e.starts_with("tls/")) {
                    return bad(format!(
                        "zenoh endpoint: must be tcp/HOST:PORT or tls/HOST:PORT (this build has the TCP and TLS transports), got {e:?}"
                    ));
                }
            }
        }
        if self.zenoh_prefix.is_empty() || self.zenoh_prefix.contains(['*', '$', '?', '#']) {
            return bad(format!("zenoh_prefix: must be a plain key expression, got {:?}", self.zenoh_prefix));
        }
        let l = &self.limits;
        for (name, v, lo, hi) in [
            ("limits.joint_limit_rad", l.joint_limit_rad, 0.01, 3.2),
            ("limits.gamma_limit_nm", l.gamma_limit_nm, 0.01, 100.0),
            ("limits.velocity_limit_rad_s", l.velocity_limit_rad_s, 0.01, 100.0),
            ("limits.hold_s", l.hold_s, 0.0, 10.0),
            ("limits.ramp_s", l.ramp_s, 0.002, 10.0),
            ("limits.hold_v_max", l.hold_v_max, 0.0, 10.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return bad(format!("{name}: must be in [{lo}, {hi}], got {v}"));
            }
        }
        if !(1..=10_000).contains(&l.max_overrun_streak) {
            return bad(format!("limits.max_overrun_streak: must be in [1, 10000], got {}", l.max_overrun_streak));
        }
        for o in &self.cors_origins {
            if !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/') {
                return bad(format!("cors_origins: each must be scheme://host[:port] without a path, got {o:?}"));
            }
        }
        let b = &self.bookings;
        if !(1..=86_400).contains(&b.min_slot_s) || !(b.min_slot_s..=86_400 * 7).contains(&b.max_slot_s) {
            return bad(format!(
                "bookings.min_slot_s, max_slot_s: need 1 <= min_slot_s <= max_slot_s <= 604800, got {} and {}",
                b.min_slot_s, b.max_slot_s
            ));
        }
        if !(1..=366).contains(&b.horizon_days) {
            return bad(format!("bookings.horizon_days: must be in [1, 366], got {}", b.horizon_days));
        }
        if !(1..=1000).contains(&b.max_upcoming) {
            return bad(format!("bookings.max_upcoming: must be in [1, 1000], got {}", b.max_upcoming));
        }
        if b.warn_before_s.len() > 8 || b.warn_before_s.iter().any(|w| !(1..=86_400).contains(w)) {
            return bad(format!("bookings.warn_before_s: at most 8 values in [1, 86400], got {:?}", b.warn_before_s));
        }
        if self.rigs.is_empty() {
            return bad("rigs: at least one rig is needed".into());
        }
        let mut seen = std::collections::HashSet::new();
        for (i, r) in self.rigs.iter().enumerate() {
            let ok = !r.id.is_empty()
                && r.id.len() <= 32
                && r.id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !ok {
                return bad(format!("rigs[{i}].id: must be 1-32 characters of [A-Za-z0-9_-], got {:?}", r.id));
            }
            if !seen.insert(r.id.clone()) {
                return bad(format!("rigs[{i}].id: {:?} is used twice", r.id));
            }
            if let Err(e) = r.payload.validate() {
                return bad(format!("rigs[{i}].{e}"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_file_and_defaults_fill_the_rest() {
        let dir = std::env::temp_dir().join(format!("rg-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("gw.toml");
        std::fs::write(
            &f,
            "listen = \"127.0.0.1:9000\"\nworkers = 3\n[[rigs]]\nid = \"a\"\n[[rigs]]\nid = \"b\"\npayload_kg = 0.3\n\
             pacing = \"unpaced\"\n[limits]\nhold_s = 0.25\n",
        )
        .unwrap();
        let args = ServeArgs { config: Some(f.clone()), workers: Some(5), ..ServeArgs::default() };
        let c = Config::load(&args).unwrap();
        assert_eq!(c.listen.port(), 9000);
        assert_eq!(c.workers, 5);
        assert_eq!(c.rigs.len(), 2);
        assert_eq!(c.rigs[1].payload.mass_kg, 0.3);
        assert_eq!(c.rigs[1].pacing, RigPacing::Unpaced);
        assert_eq!(c.limits.hold_s, 0.25);
        assert_eq!(c.data_dir, PathBuf::from("./data"));
        // A typo in an enum is an error naming the allowed values, never a silent default.
        std::fs::write(&f, "[[rigs]]\nid = \"x\"\npacing = \"pacde\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().contains("paced") && e.to_string().contains("unpaced"), "{e}");
        std::fs::write(&f, "[[rigs]]\nid = \"x\"\nkind = \"hardware\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().contains("kind") || e.to_string().contains("sim"), "{e}");
        std::fs::write(&f, "colour = 1\n").unwrap();
        assert!(matches!(
            Config::load(&ServeArgs { config: Some(f), ..ServeArgs::default() }),
            Err(ConfigError::Parse(_))
        ));
        let e = Config::load(&ServeArgs { workers: Some(0), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().starts_with("workers"), "{e}");
        assert!(matches!(
            Config::load(&ServeArgs { config: Some(dir.join("nope.toml")), ..ServeArgs::default() }),
            Err(ConfigError::Missing(_))
        ));
    }

    #[test]
    fn real_rigs_need_their_link_and_name_the_key_that_is_wrong() {
        let dir = std::env::temp_dir().join(format!("rg-config-hw-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("gw.toml");
        let load = |text: &str| {
            std::fs::write(&f, text).unwrap();
            Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() })
        };
        let c = load(
            "[[rigs]]\nid = \"arm1\"\nkind = \"udp\"\nnode = \"127.0.0.1:9100\"\nsilence_ms = 40\n\
             encoder_counts_per_rev = 4096\n[[rigs]]\nid = \"arm2\"\nkind = \"serial\"\ndevice = \"/dev/ttyACM0\"\n",
        )
        .unwrap();
        let h = c.rigs[0].hw.as_ref().unwrap();
        assert_eq!(h.link, NodeLink::Udp("127.0.0.1:9100".parse().unwrap()));
        assert_eq!(h.limits.silence_us, 40_000);
        assert_eq!(h.calibration.encoder_counts_per_rev, 4096.0);
        assert_eq!(c.rigs[1].hw.as_ref().unwrap().link, NodeLink::Serial("/dev/ttyACM0".into()));
        assert!(c.rigs[1].kind.is_hardware());
        assert_eq!(c.rigs[0].cpu, None);
        assert_eq!(load("[[rigs]]\nid = \"a\"\ncpu = 0\n").unwrap().rigs[0].cpu, Some(0));
        for (text, starts) in [
            ("[[rigs]]\nid = \"a\"\ncpu = 4096\n", "rigs[0].cpu: must be a CPU of this machine"),
            ("[[rigs]]\nid = \"a\"\nkind = \"udp\"\n", "rigs[0].node: a udp rig needs"),
            ("[[rigs]]\nid = \"a\"\nkind = \"udp\"\nnode = \"nowhere\"\n", "rigs[0].node: must be HOST:PORT"),
            ("[[rigs]]\nid = \"a\"\nkind = \"serial\"\n", "rigs[0].device: a serial rig needs"),
            ("[[rigs]]\nid = \"a\"\nnode = \"127.0.0.1:1\"\n", "rigs[0].node: only for a real rig"),
            (
                "[[rigs]]\nid = \"a\"\nkind = \"udp\"\nnode = \"127.0.0.1:1\"\nsilence_ms = 5\n",
                "rigs[0].silence_ms: must be in [10, 1000]",
            ),
            (
                "[[rigs]]\nid = \"a\"\nkind = \"udp\"\nnode = \"127.0.0.1:1\"\ngauge_nm_per_code = 0\n",
                "rigs[0].gauge_nm_per_code",
            ),
        ] {
            let e = load(text).unwrap_err().to_string();
            assert!(e.starts_with(starts), "{text}: {e}");
        }
    }

    #[test]
    fn nested_keys_come_from_the_environment() {
        #[allow(clippy::result_large_err)]
        figment::Jail::expect_with(|jail| {
            jail.set_env("RIG_GATEWAY_LIMITS__HOLD_S", "0.3");
            jail.set_env("RIG_GATEWAY_WORKERS", "3");
            // Variables of other parts of the product are not config keys.
            jail.set_env("RIG_GATEWAY_LOG", "debug");
            let c = Config::load(&ServeArgs::default()).map_err(|e| e.to_string())?;
            assert_eq!(c.limits.hold_s, 0.3);
            assert_eq!(c.workers, 3);
            Ok(())
        });
    }
}
