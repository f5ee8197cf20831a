//! The TOML file's layout: the layers figment merges (file, environment, flags), every
//! key optional, unknown keys refused.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::*;

/// `[bookings]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileBookings {
    /// Shortest and longest slot a student may book, seconds (defaults 60 and 7200).
    pub(super) min_slot_s: Option<u64>,
    pub(super) max_slot_s: Option<u64>,
    /// How far ahead a student may book, days (default 14).
    pub(super) horizon_days: Option<u64>,
    /// Upcoming slots a student may hold (default 10).
    pub(super) max_upcoming: Option<u64>,
    /// Slots a student may book per week (default: no limit).
    pub(super) max_per_week: Option<u64>,
    /// Seconds before a slot's end at which its holder is warned (default [300, 60]).
    pub(super) warn_before_s: Option<Vec<u64>>,
}

/// `[quotas]`; every key optional; 0 turns a limit off.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileQuotas {
    /// Experiments a student may have queued or running at once (default 10).
    pub(super) max_live_jobs: Option<u64>,
    /// Experiments a student may submit per hour (default 300).
    pub(super) jobs_per_hour: Option<u64>,
    /// Analyses and replays a student may run per hour (default 600).
    pub(super) analyses_per_hour: Option<u64>,
}

/// `[limits]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileLimits {
    pub(super) joint_limit_rad: Option<f64>,
    pub(super) gamma_limit_nm: Option<f64>,
    pub(super) velocity_limit_rad_s: Option<f64>,
    pub(super) max_overrun_streak: Option<u64>,
    pub(super) hold_s: Option<f64>,
    pub(super) ramp_s: Option<f64>,
    pub(super) hold_v_max: Option<f64>,
}

/// Megabytes in the `[storage]` keys: 10^6 bytes, as the gateway's messages print them.
pub(super) const MB: u64 = 1_000_000;

/// `[storage]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileStorage {
    /// New records are refused (507) when they would leave less than this free, MB.
    pub(super) min_free_mb: Option<u64>,
    /// Reserve file released at the first "disk full" so records can still be closed, MB.
    pub(super) reserve_mb: Option<u64>,
    /// Test hook: while this file exists and holds `full`, `io`, `read_only` or `busy`,
    /// every write fails with that fault.
    pub(super) fault_injection_file: Option<PathBuf>,
    /// Remove the samples of experiments finished more than this many days ago (records and
    /// metrics stay), 1-36500; unset keeps everything.
    pub(super) retention_days: Option<u32>,
    /// Largest storage one owner's records may take, MB; unset is unlimited.
    pub(super) quota_mb_per_owner: Option<u64>,
    /// Video a realtime run keeps at most, MB (default 64; 0 keeps none).
    pub(super) camera_mb_per_run: Option<u64>,
    /// Frames a second of a run's video kept, 1-30 (default 10).
    pub(super) camera_record_fps: Option<u32>,
}

/// `[http]`; every key optional.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileHttp {
    /// Addresses or networks (`"10.0.0.0/8"`) of reverse proxies whose X-Forwarded-For and
    /// X-Forwarded-Proto are believed (default: none).
    pub(super) trusted_proxies: Option<Vec<String>>,
    /// Seconds a client has to send a request's headers; also an idle connection's life (default 10).
    pub(super) header_timeout_s: Option<u64>,
    /// Longest silence inside a request body, seconds (default 10).
    pub(super) body_timeout_s: Option<u64>,
    /// Connections at once (default 4096), and from one address (default 256).
    pub(super) max_connections: Option<usize>,
    pub(super) max_connections_per_address: Option<usize>,
    /// Password checks at once (default 2; each takes 19 MiB for ~50 ms).
    pub(super) max_concurrent_logins: Option<usize>,
}

/// The merged layers, before defaults and validation. The key names are the TOML file's.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Layers {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) listen: Option<SocketAddr>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) data_dir: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) workers: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) batch_nice: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) max_body_bytes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) rt_priority: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) heartbeat_ms: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) rigs: Option<Vec<FileRig>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) zenoh_listen: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) zenoh_connect: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) zenoh_prefix: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) limits: Option<FileLimits>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) storage: Option<FileStorage>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) cors_origins: Option<Vec<String>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) bookings: Option<FileBookings>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) quotas: Option<FileQuotas>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) fleet: Option<FileFleet>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) zenoh_security: Option<ZenohSecurity>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) http: Option<FileHttp>,
    /// "all" or "idle" (default: "idle" when listening beyond loopback, else "all").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) zenoh_telemetry: Option<ZenohTelemetry>,
    /// The address students use (a reverse proxy's), e.g. "https://rig.lab.example.edu".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) public_url: Option<String>,
    /// `[sso]`: the university's OpenID provider.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) sso: Option<super::sso::FileSso>,
}

/// `[fleet]`.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileFleet {
    /// `--fleet`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) enabled: Option<bool>,
    /// This gateway's name in the fleet (default: the first rig's id).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) name: Option<String>,
    /// The secret every gateway of the fleet shares (forwarded requests are signed with it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) credential: Option<String>,
}

/// Top-level keys, the only environment variables the config layer reads.
pub(super) const KEYS: [&str; 22] = [
    "listen",
    "data_dir",
    "workers",
    "batch_nice",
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
    "http",
    "zenoh_telemetry",
    "public_url",
    "sso",
];

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileRig {
    pub(super) id: String,
    #[serde(default)]
    pub(super) kind: RigKind,
    #[serde(default)]
    pub(super) payload_kg: f64,
    #[serde(default)]
    pub(super) pacing: RigPacing,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) node: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) device: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) encoder_counts_per_rev: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) gauge_nm_per_code: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) gauge_offset_code: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) silence_ms: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) applied_tolerance_mv: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) cpu: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) spin_us: Option<u32>,
    /// "none", "synthetic", "http://..." (MJPEG), "rtsp://..." (H.264) or "/dev/videoN".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) camera: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) camera_fps: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) camera_width: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) camera_height: Option<u32>,
}

impl FileRig {
    /// The rig's camera: by default the synthetic one for a simulated rig, none for a real
    /// one; an error names the key (`rigs[i].` is added by the caller).
    pub(super) fn camera(&self) -> Result<Option<super::camera::CameraConfig>, String> {
        use super::camera::{CameraConfig, CameraSource};
        let source = match self.camera.as_deref() {
            Some(s) => CameraSource::parse(s)?,
            None if self.kind == RigKind::Sim => Some(CameraSource::Synthetic),
            None => None,
        };
        let fps = self.camera_fps.unwrap_or(15);
        if !(1..=30).contains(&fps) {
            return Err(format!("camera_fps: must be in [1, 30], got {fps}"));
        }
        let (width, height) = (self.camera_width.unwrap_or(640), self.camera_height.unwrap_or(480));
        if !(160..=1920).contains(&width) || width % 32 != 0 {
            return Err(format!("camera_width: must be a multiple of 32 in [160, 1920], got {width}"));
        }
        if !(120..=1080).contains(&height) || height % 4 != 0 {
            return Err(format!("camera_height: must be a multiple of 4 in [120, 1080], got {height}"));
        }
        Ok(source.map(|source| CameraConfig { source, fps, width, height }))
    }

    /// The link and calibration of a real rig; an error names the key (`rigs[i].` is added
    /// by the caller).
    pub(super) fn hw(&self) -> Result<Option<HwRigConfig>, String> {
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
        calibration.validate().map_err(|e| e.to_string())?;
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

impl Layers {
    pub(super) fn from_args(a: &ServeArgs) -> Self {
        Self {
            listen: a.listen,
            data_dir: a.data_dir.clone(),
            workers: a.workers,
            batch_nice: None,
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
