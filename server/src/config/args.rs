//! The flags of `serve` (each also read from `RIG_GATEWAY_<NAME>`).

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;

/// How log lines are written (`--log-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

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
    /// Optional TOML file: the top-level keys listen, public_url, data_dir, workers,
    /// batch_nice, max_body_bytes, rt_priority, heartbeat_ms, cors_origins, zenoh_listen, zenoh_connect,
    /// zenoh_prefix, zenoh_telemetry, and the sections [[rigs]], [limits], [storage],
    /// [bookings], [quotas], [fleet], [zenoh_security], [http]. `rig-gateway config example`
    /// prints them all with their defaults and what each does; `rig-gateway config check`
    /// checks a file. Precedence: flags, then environment, then this file, then defaults.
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
    /// Log lines on stderr: "text" (colours only on a terminal) or "json" (one object a
    /// line, for a log collector) [default: text].
    #[arg(long, env = "RIG_GATEWAY_LOG_FORMAT", value_enum)]
    pub log_format: Option<LogFormat>,
    /// List every rig of the Zenoh network in /api/v1/rigs and forward requests for other
    /// gateways' rigs to them (needs Zenoh and `[fleet] credential`).
    #[arg(long, env = "RIG_GATEWAY_FLEET")]
    pub fleet: bool,
}
