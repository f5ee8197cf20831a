//! Loading: flags over the environment over the TOML file over defaults, then every value
//! checked in one place, each error naming its key and the allowed range.

use figment::providers::{Env, Format, Serialized, Toml};
use figment::Figment;
use rt_core::params::Payload;

use super::file::*;
use super::*;

/// The batch simulations' default nice increment: measured on 2026-12-24 (BENCHMARKS.md,
/// issue 30), 3 halves a submission's admission against 0 at the same jobs/s, while 10
/// cost a quarter of the jobs/s (the writer's groups shrank to a fraction of a job each).
const DEFAULT_BATCH_NICE: i32 = 3;

/// A pinned simulated loop's default early wake: above an idle core's wake-up on the
/// project's VM at its 99th percentile (37-74 us with no spin; with 50, two layouts of four
/// were above cyclictest's 1.2x; with 100, none of four: BENCHMARKS.md, issue 30), for 5 % of
/// the reserved core.
const DEFAULT_SPIN_US: u32 = 100;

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
                    // The machine's CPUs, not this process's share of them: an isolated core
                    // (`isolcpus`) is outside the mask and is the one to pin a loop to.
                    // SAFETY: sysconf has no preconditions.
                    let conf = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
                    let cpus = usize::try_from(conf).unwrap_or(1).clamp(1, libc::CPU_SETSIZE as usize);
                    if let Some(c) = r.cpu.filter(|c| *c >= cpus) {
                        return Err(ConfigError::Invalid(format!(
                            "rigs[{i}].cpu: must be a CPU of this machine, 0..={}, got {c}",
                            cpus - 1
                        )));
                    }
                    // A real rig's loop is paced by its I/O node's replies, not by a sleep.
                    let paced_here = !r.kind.is_hardware();
                    let spin_us = r.spin_us.unwrap_or(if r.cpu.is_some() && paced_here { DEFAULT_SPIN_US } else { 0 });
                    if spin_us > 500 {
                        return Err(ConfigError::Invalid(format!(
                            "rigs[{i}].spin_us: must be in [0, 500], got {spin_us}"
                        )));
                    }
                    if spin_us > 0 && r.cpu.is_none() {
                        return Err(ConfigError::Invalid(format!(
                            "rigs[{i}].spin_us: needs cpu = N (a core of the loop's own to spin on), got spin_us = {spin_us} without cpu"
                        )));
                    }
                    if spin_us > 0 && !paced_here {
                        return Err(ConfigError::Invalid(format!(
                            "rigs[{i}].spin_us: only for a simulated rig (a real rig's loop is paced by its I/O node), got {spin_us}"
                        )));
                    }
                    let shared = out.iter().position(|o: &RigConfig| o.cpu.is_some() && o.cpu == r.cpu);
                    if let Some(j) = shared.filter(|&j| spin_us > 0 || out[j].spin_us > 0) {
                        return Err(ConfigError::Invalid(format!(
                            "rigs[{i}].cpu: rigs[{j}] runs on cpu {} too, and a loop that spins needs its core to itself \
                             (give each its own cpu, or spin_us = 0 on both)",
                            r.cpu.unwrap_or(0)
                        )));
                    }
                    let camera = r.camera().map_err(|e| ConfigError::Invalid(format!("rigs[{i}].{e}")))?;
                    out.push(RigConfig {
                        spin_us,
                        camera,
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
                spin_us: 0,
                camera: Some(super::camera::CameraConfig {
                    source: super::camera::CameraSource::Synthetic,
                    fps: 15,
                    width: 640,
                    height: 480,
                }),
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
        let rd = super::camera::RecordPolicy::default();
        let record_fps = st.camera_record_fps.unwrap_or(rd.fps);
        if !(1..=30).contains(&record_fps) {
            return Err(ConfigError::Invalid(format!(
                "storage.camera_record_fps: must be in [1, 30], got {record_fps}"
            )));
        }
        let camera_mb = st.camera_mb_per_run.unwrap_or(rd.budget_bytes / MB);
        if camera_mb > 16_384 {
            return Err(ConfigError::Invalid(format!(
                "storage.camera_mb_per_run: must be in [0, 16384], got {camera_mb}"
            )));
        }
        let camera_record = super::camera::RecordPolicy { fps: record_fps, budget_bytes: camera_mb * MB };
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
            analyses_per_hour: fq.analyses_per_hour.map_or(qd.analyses_per_hour, |v| (v > 0).then_some(v)),
        };
        let ff = l.fleet.unwrap_or_default();
        let fleet = FleetConfig {
            enabled: ff.enabled.unwrap_or(false),
            name: ff.name.unwrap_or_else(|| rigs.first().map_or_else(|| "gateway".into(), |r| r.id.clone())),
            credential: ff.credential.filter(|c| !c.is_empty()),
        };
        let hd = HttpLimits::default();
        let fh = l.http.unwrap_or_default();
        let mut trusted_proxies = Vec::new();
        for (i, t) in fh.trusted_proxies.unwrap_or_default().iter().enumerate() {
            let n = IpNet::parse(t).map_err(|e| ConfigError::Invalid(format!("http.trusted_proxies[{i}]: {e}")))?;
            trusted_proxies.push(n);
        }
        let secs = |key: &str, v: Option<u64>, d: std::time::Duration| match v {
            None => Ok(d),
            Some(s) if (1..=3600).contains(&s) => Ok(std::time::Duration::from_secs(s)),
            Some(s) => Err(ConfigError::Invalid(format!("http.{key}: must be in [1, 3600], got {s}"))),
        };
        let count = |key: &str, v: Option<usize>, d: usize, hi: usize| match v {
            None => Ok(d),
            Some(n) if (1..=hi).contains(&n) => Ok(n),
            Some(n) => Err(ConfigError::Invalid(format!("http.{key}: must be in [1, {hi}], got {n}"))),
        };
        let http = HttpLimits {
            trusted_proxies,
            header_timeout: secs("header_timeout_s", fh.header_timeout_s, hd.header_timeout)?,
            body_timeout: secs("body_timeout_s", fh.body_timeout_s, hd.body_timeout)?,
            max_connections: count("max_connections", fh.max_connections, hd.max_connections, 100_000)?,
            max_connections_per_address: count(
                "max_connections_per_address",
                fh.max_connections_per_address,
                hd.max_connections_per_address,
                100_000,
            )?,
            max_concurrent_logins: count(
                "max_concurrent_logins",
                fh.max_concurrent_logins,
                hd.max_concurrent_logins,
                64,
            )?,
        };
        let public_url = l.public_url.as_deref().map(parse_public_url).transpose().map_err(ConfigError::Invalid)?;
        let (sso, password_login) = super::sso::resolve(l.sso).map_err(ConfigError::Invalid)?;
        let cfg = Self {
            sso,
            password_login,
            public_url,
            zenoh_telemetry: l.zenoh_telemetry,
            http,
            fleet,
            zenoh_security: l.zenoh_security.unwrap_or_default(),
            listen: l.listen.unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], 8080))),
            data_dir: l.data_dir.unwrap_or_else(|| PathBuf::from("./data")),
            workers: l.workers.unwrap_or(workers_default),
            batch_nice: l.batch_nice.unwrap_or(DEFAULT_BATCH_NICE),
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
            camera_record,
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
        if !(1..=256).contains(&self.workers) {
            return bad(format!("workers: must be in [1, 256], got {}", self.workers));
        }
        if !(0..=19).contains(&self.batch_nice) {
            return bad(format!("batch_nice: must be in [0, 19], got {}", self.batch_nice));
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
        // After the rigs: without a `[fleet] name`, the name is the first rig's id, and a bad
        // id is named as the rig's.
        if !self.fleet.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            || self.fleet.name.is_empty()
        {
            return bad(format!("fleet.name: letters, digits, - and _ only, got {:?}", self.fleet.name));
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
        assert_eq!(c.batch_nice, 3, "batch simulations yield by default");
        std::fs::write(&f, "batch_nice = 0\n").unwrap();
        assert_eq!(Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap().batch_nice, 0);
        std::fs::write(&f, "batch_nice = 20\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert_eq!(e.to_string(), "batch_nice: must be in [0, 19], got 20");
        // A typo in an enum is an error naming the allowed values, never a silent default.
        std::fs::write(&f, "[[rigs]]\nid = \"x\"\npacing = \"pacde\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().contains("paced") && e.to_string().contains("unpaced"), "{e}");
        std::fs::write(&f, "[[rigs]]\nid = \"x\"\nkind = \"hardware\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().contains("kind") || e.to_string().contains("sim"), "{e}");
        // A bad rig id is named as the rig's, not as the fleet name it also defaults.
        std::fs::write(&f, "[[rigs]]\nid = \"arm 1\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().starts_with("rigs[0].id: "), "{e}");
        std::fs::write(&f, "[fleet]\nname = \"gw 1\"\n").unwrap();
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap_err();
        assert!(e.to_string().starts_with("fleet.name: "), "{e}");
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

    /// The shipped example (`deploy/gateway.example.toml`, `rig-gateway config example`)
    /// names every section and sets every key it sets to the default: loading it changes
    /// nothing. Each commented-out key, uncommented, is a valid configuration too.
    #[test]
    fn the_example_config_is_the_defaults_and_names_every_section() {
        let dir = std::env::temp_dir().join(format!("rg-config-ex-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("gw.toml");
        let ex = super::EXAMPLE;
        std::fs::write(&f, ex).unwrap();
        let from_example = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).unwrap();
        assert_eq!(from_example, Config::load(&ServeArgs::default()).unwrap());
        for section in
            ["[[rigs]]", "[limits]", "[storage]", "[bookings]", "[quotas]", "[fleet]", "[zenoh_security]", "[http]"]
        {
            assert!(ex.contains(&format!("\n{section}\n")), "the example has {section}");
        }
        for key in KEYS {
            assert!(
                ex.contains(&format!("\n{key} = "))
                    || ex.contains(&format!("\n# {key} = "))
                    || ex.contains(&format!("[{key}]")),
                "the example names {key}"
            );
        }
        // Uncomment the optional keys of the top level and the sections (not the real
        // rig's, nor zenoh_connect beside zenoh_listen): still valid, and each is used.
        let mut text = String::new();
        let mut in_real_rig = false;
        for line in ex.lines() {
            if line.starts_with("# [[rigs]]") {
                in_real_rig = true;
            }
            if line.starts_with("# ---") {
                in_real_rig = false;
            }
            // Not those that need this machine's files or cores.
            let here =
                ["zenoh_connect", "cpu", "spin_us", "root_ca", "certificate", "private_key", "client_secret_file"];
            let opt = line
                .strip_prefix("# ")
                .filter(|l| !in_real_rig && l.contains(" = ") && !here.iter().any(|k| l.starts_with(k)));
            text.push_str(opt.unwrap_or(line));
            text.push('\n');
        }
        std::fs::write(&f, &text).unwrap();
        let c = Config::load(&ServeArgs { config: Some(f), ..ServeArgs::default() }).unwrap();
        assert_eq!(c.public_url.as_deref(), Some("https://rig.lab.example.edu"));
        assert_eq!(c.storage.retention_days, Some(365));
        assert_eq!(c.fleet.credential.as_deref(), Some("a long random string"));
        assert_eq!(c.zenoh_security.user.as_deref(), Some("gateway"));
        assert_eq!(c.bookings.max_per_week, Some(3));
        assert_eq!(c.sso.as_ref().map(|s| s.issuer.as_str()), Some("https://login.uni.example.edu"));
        assert!(c.password_login, "the example keeps password login on");
    }

    #[test]
    fn a_public_url_is_an_origin_alone() {
        assert_eq!(parse_public_url("https://rig.lab.example.edu/"), Ok("https://rig.lab.example.edu".into()));
        assert_eq!(parse_public_url("http://127.0.0.1:8443"), Ok("http://127.0.0.1:8443".into()));
        for bad in ["rig.lab.example.edu", "ftp://x", "https://", "https://x/rig", "https://x?a=1", "https://u@x"] {
            let e = parse_public_url(bad).unwrap_err();
            assert!(e.starts_with("public_url: "), "{bad}: {e}");
        }
    }

    #[test]
    fn experiments_stay_off_a_zenoh_network_that_leaves_the_machine() {
        let with = |a: ServeArgs| Config::load(&a).unwrap().zenoh_private();
        assert!(!with(ServeArgs::default()), "the default loopback listener");
        assert!(with(ServeArgs { zenoh_listen: Some("tcp/0.0.0.0:7447".into()), ..ServeArgs::default() }));
        assert!(!with(ServeArgs { zenoh_connect: Some("tcp/router.lab:7447".into()), ..ServeArgs::default() }));
        assert!(!with(ServeArgs { zenoh_listen: Some("tcp/127.0.0.1:9000".into()), ..ServeArgs::default() }));
        let dir = std::env::temp_dir().join(format!("rg-config-zt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("gw.toml");
        std::fs::write(&f, "zenoh_telemetry = \"idle\"\n").unwrap();
        assert!(with(ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }));
        std::fs::write(&f, "zenoh_telemetry = \"all\"\nzenoh_listen = \"tcp/0.0.0.0:7447\"\n").unwrap();
        assert!(!with(ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }));
        std::fs::write(&f, "zenoh_telemetry = \"some\"\n").unwrap();
        assert!(Config::load(&ServeArgs { config: Some(f), ..ServeArgs::default() }).is_err());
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
        assert_eq!(c.rigs[0].spin_us, 0, "an unpinned loop never spins");
        assert_eq!(load("[[rigs]]\nid = \"a\"\ncpu = 0\n").unwrap().rigs[0].spin_us, 100);
        assert_eq!(load("[[rigs]]\nid = \"a\"\ncpu = 0\nspin_us = 0\n").unwrap().rigs[0].spin_us, 0);
        assert_eq!(load("[[rigs]]\nid = \"a\"\ncpu = 0\nspin_us = 120\n").unwrap().rigs[0].spin_us, 120);
        let hw = load("[[rigs]]\nid = \"a\"\nkind = \"udp\"\nnode = \"127.0.0.1:1\"\ncpu = 0\n").unwrap();
        assert_eq!(hw.rigs[0].spin_us, 0, "a real rig's loop is paced by its node: no spin");
        // Two loops may share a core if neither spins.
        let two =
            load("[[rigs]]\nid = \"a\"\ncpu = 0\nspin_us = 0\n[[rigs]]\nid = \"b\"\ncpu = 0\nspin_us = 0\n").unwrap();
        assert_eq!(two.rigs.len(), 2);
        for (text, starts) in [
            ("[[rigs]]\nid = \"a\"\ncpu = 4096\n", "rigs[0].cpu: must be a CPU of this machine"),
            ("[[rigs]]\nid = \"a\"\ncpu = 0\nspin_us = 501\n", "rigs[0].spin_us: must be in [0, 500], got 501"),
            ("[[rigs]]\nid = \"a\"\nspin_us = 20\n", "rigs[0].spin_us: needs cpu = N"),
            (
                "[[rigs]]\nid = \"a\"\nkind = \"udp\"\nnode = \"127.0.0.1:1\"\ncpu = 0\nspin_us = 20\n",
                "rigs[0].spin_us: only for a simulated rig",
            ),
            (
                "[[rigs]]\nid = \"a\"\ncpu = 0\n[[rigs]]\nid = \"b\"\ncpu = 0\n",
                "rigs[1].cpu: rigs[0] runs on cpu 0 too",
            ),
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
}
