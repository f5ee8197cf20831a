//! Configuration, parsed once: command-line flags, then `RIG_GATEWAY_*` environment
//! variables (clap reads both), then an optional TOML file, then defaults.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};
use rt_core::params::Payload;
use serde::Deserialize;

/// rig-gateway: remote experiments on a single-link flexible arm (simulated or real).
#[derive(Debug, Parser)]
#[command(name = "rig-gateway", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub serve: ServeArgs,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the gateway (the default).
    Serve(ServeArgs),
    /// Run one simulated experiment without a server; print its metrics as JSON.
    Run(RunArgs),
    /// Submit an experiment to a running gateway; with --wait, wait for it and exit non-zero
    /// unless it succeeded.
    Submit(SubmitArgs),
}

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
    /// id, kind = "sim", payload_kg, pacing = "paced" | "unpaced"; [limits] with
    /// joint_limit_rad, gamma_limit_nm, velocity_limit_rad_s, max_overrun_streak, hold_s,
    /// ramp_s, hold_v_max).
    #[arg(long, env = "RIG_GATEWAY_CONFIG")]
    pub config: Option<PathBuf>,
    /// Worker threads for batch simulations [default: the machine's cores].
    #[arg(long, env = "RIG_GATEWAY_WORKERS")]
    pub workers: Option<usize>,
    /// Largest accepted request body in bytes [default: 65536].
    #[arg(long, env = "RIG_GATEWAY_MAX_BODY_BYTES")]
    pub max_body_bytes: Option<usize>,
    /// SCHED_FIFO priority of the rigs' loop threads, 1-99; 0 disables real-time scheduling
    /// [default: 50].
    #[arg(long, env = "RIG_GATEWAY_RT_PRIORITY")]
    pub rt_priority: Option<i32>,
    /// The loop stops the arm if the server's heartbeat is older than this, ms [default: 1000].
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
}

/// Experiment flags shared by `run` and `submit`.
#[derive(Debug, Clone, Args)]
pub struct ExperimentArgs {
    /// irc | pd | irc-classic.
    #[arg(long, default_value = "irc")]
    pub controller: String,
    /// Gains as JSON, e.g. '{"kc":0.7,"df":1.0}' (missing keys take the paper's values).
    #[arg(long)]
    pub gains_json: Option<String>,
    /// Payload mass, kg (0..=0.3).
    #[arg(long, default_value_t = 0.0)]
    pub payload_kg: f64,
    /// Payload inertia, kg m^2.
    #[arg(long, default_value_t = 0.0)]
    pub payload_inertia: f64,
    /// table1 | eq24.
    #[arg(long, default_value = "table1")]
    pub plant: String,
    /// Trajectory as JSON, e.g. '{"kind":"bezier","order":4,"target_rad":0.5,"duration_s":1}'.
    #[arg(long)]
    pub trajectory_json: Option<String>,
    /// Record length, s.
    #[arg(long, default_value_t = 5.0)]
    pub duration_s: f64,
    /// Seed of the simulated sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// Write every sample as CSV (with the metadata header) to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct SubmitArgs {
    /// Gateway URL.
    #[arg(long, env = "RIG_GATEWAY_URL", default_value = "http://127.0.0.1:8080")]
    pub url: String,
    /// Rig id.
    #[arg(long, default_value = "sim")]
    pub rig: String,
    /// batch | realtime.
    #[arg(long, default_value = "batch")]
    pub pacing: String,
    #[arg(long)]
    pub owner: Option<String>,
    #[command(flatten)]
    pub experiment: ExperimentArgs,
    /// Wait for the experiment to end; exit code 0 only if it succeeded.
    #[arg(long)]
    pub wait: bool,
    /// Write the samples as CSV to this file once it has ended (implies --wait).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One rig of the gateway.
#[derive(Debug, Clone, PartialEq)]
pub struct RigConfig {
    pub id: String,
    /// Only "sim" in this build (the hardware backend needs the `hw` crate).
    pub kind: String,
    pub payload: Payload,
    /// Realtime jobs of a simulated rig: paced at 500 Hz (the default, like the real arm) or
    /// unpaced (as fast as the CPU allows, still through the loop: live replays and tests).
    pub unpaced: bool,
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
    pub zenoh: crate::zenoh_io::ZenohMode,
    pub zenoh_prefix: String,
    /// Safety limits of every rig's loop (TOML `[limits]`).
    pub limits: rt_core::rt::SafetyLimits,
}

/// `[limits]` in the TOML file; every key optional.
#[derive(Debug, Default, Deserialize)]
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

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    listen: Option<SocketAddr>,
    data_dir: Option<PathBuf>,
    workers: Option<usize>,
    max_body_bytes: Option<usize>,
    rt_priority: Option<i32>,
    heartbeat_ms: Option<u64>,
    rigs: Option<Vec<FileRig>>,
    zenoh_listen: Option<String>,
    zenoh_connect: Option<String>,
    zenoh_prefix: Option<String>,
    limits: Option<FileLimits>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRig {
    id: String,
    #[serde(default = "sim")]
    kind: String,
    #[serde(default)]
    payload_kg: f64,
    /// "paced" (default) or "unpaced".
    #[serde(default)]
    pacing: Option<String>,
}

fn sim() -> String {
    "sim".into()
}

/// A configuration problem, named precisely.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl Config {
    /// Merges flags/env over the TOML file over defaults, and validates.
    pub fn load(args: &ServeArgs) -> Result<Self, ConfigError> {
        let file = match &args.config {
            Some(p) => read_file(p)?,
            None => FileConfig::default(),
        };
        let workers_default = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
        let rigs = match file.rigs {
            Some(rs) => rs
                .into_iter()
                .map(|r| RigConfig {
                    unpaced: r.pacing.as_deref() == Some("unpaced"),
                    id: r.id,
                    kind: r.kind,
                    payload: Payload::new(r.payload_kg),
                })
                .collect(),
            None => {
                vec![RigConfig { id: "sim".into(), kind: "sim".into(), payload: Payload::default(), unpaced: false }]
            }
        };
        let prio = args.rt_priority.or(file.rt_priority).unwrap_or(50);
        use crate::zenoh_io::ZenohMode;
        let zenoh = match (
            args.zenoh_connect.clone().or(file.zenoh_connect),
            args.zenoh_listen.clone().or(file.zenoh_listen),
        ) {
            (Some(c), None) => ZenohMode::Connect(vec![c]),
            (Some(_), Some(_)) => {
                return Err(ConfigError::Invalid("zenoh_listen and zenoh_connect: give one or the other".into()))
            }
            (None, Some(l)) if l == "off" => ZenohMode::Off,
            (None, Some(l)) => ZenohMode::Listen(vec![l]),
            (None, None) => ZenohMode::Listen(vec!["tcp/127.0.0.1:7447".into()]),
        };
        let cfg = Self {
            listen: args.listen.or(file.listen).unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 8080))),
            data_dir: args.data_dir.clone().or(file.data_dir).unwrap_or_else(|| PathBuf::from("./data")),
            workers: args.workers.or(file.workers).unwrap_or(workers_default),
            max_body_bytes: args.max_body_bytes.or(file.max_body_bytes).unwrap_or(64 * 1024),
            rt_priority: (prio != 0).then_some(prio),
            heartbeat_ms: args.heartbeat_ms.or(file.heartbeat_ms).unwrap_or(1000),
            rigs,
            zenoh,
            zenoh_prefix: args.zenoh_prefix.clone().or(file.zenoh_prefix).unwrap_or_else(|| "lab".into()),
            limits: {
                let d = rt_core::rt::SafetyLimits::default();
                let f = file.limits.unwrap_or_default();
                rt_core::rt::SafetyLimits {
                    joint_limit_rad: f.joint_limit_rad.unwrap_or(d.joint_limit_rad),
                    gamma_limit_nm: f.gamma_limit_nm.unwrap_or(d.gamma_limit_nm),
                    velocity_limit_rad_s: f.velocity_limit_rad_s.unwrap_or(d.velocity_limit_rad_s),
                    max_overrun_streak: f.max_overrun_streak.unwrap_or(d.max_overrun_streak),
                    hold_s: f.hold_s.unwrap_or(d.hold_s),
                    ramp_s: f.ramp_s.unwrap_or(d.ramp_s),
                    hold_v_max: f.hold_v_max.unwrap_or(d.hold_v_max),
                    ..d
                }
            },
        };
        cfg.validate()?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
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
        if let crate::zenoh_io::ZenohMode::Listen(eps) | crate::zenoh_io::ZenohMode::Connect(eps) = &self.zenoh {
            for e in eps {
                if !e.starts_with("tcp/") {
                    return bad(format!(
                        "zenoh endpoint: must be tcp/HOST:PORT (this build has only the TCP transport), got {e:?}"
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
            if r.kind != "sim" {
                return bad(format!(
                    "rigs[{i}].kind: must be \"sim\" (the hardware backend is not part of this build), got {:?}",
                    r.kind
                ));
            }
            if let Err(e) = r.payload.validate() {
                return bad(format!("rigs[{i}].{e}"));
            }
        }
        Ok(())
    }
}

fn read_file(path: &Path) -> Result<FileConfig, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.into(), source })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.into(), message: e.to_string() })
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
            "listen = \"127.0.0.1:9000\"\nworkers = 3\n[[rigs]]\nid = \"a\"\n[[rigs]]\nid = \"b\"\npayload_kg = 0.3\n",
        )
        .unwrap();
        let args = ServeArgs { config: Some(f.clone()), workers: Some(5), ..ServeArgs::default() };
        let c = Config::load(&args).unwrap();
        assert_eq!(c.listen.port(), 9000);
        assert_eq!(c.workers, 5);
        assert_eq!(c.rigs.len(), 2);
        assert_eq!(c.rigs[1].payload.mass_kg, 0.3);
        assert_eq!(c.data_dir, PathBuf::from("./data"));
        std::fs::write(&f, "[[rigs]]\nid = \"x\"\nkind = \"hardware\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().contains("rigs[0].kind"), "{e}");
        std::fs::write(&f, "colour = 1\n").unwrap();
        assert!(matches!(
            Config::load(&ServeArgs { config: Some(f), ..ServeArgs::default() }),
            Err(ConfigError::Parse { .. })
        ));
        let e = Config::load(&ServeArgs { workers: Some(0), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().starts_with("workers"), "{e}");
    }
}
