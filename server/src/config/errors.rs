//! figment's errors said the way the range checks say theirs: the key as the docs write it
//! (`rigs[0].cpu`, `RIG_GATEWAY_BATCH_NICE`; figment's own message prefixes its profile,
//! `default.`), where it came from, what the key takes (its range, when it has one) and
//! what it got. A new user who typed `batch_nice = "3"` reads what to write instead.

use figment::error::{Actual, Kind};

/// The ranges `load.rs` checks, for the keys that take a number: (key, lo, hi). `rigs[]`
/// stands for any rig. Cross-checked against the checks themselves by a unit test.
pub(super) const RANGES: &[(&str, f64, f64)] = &[
    ("workers", 1.0, 256.0),
    ("batch_nice", 0.0, 19.0),
    ("max_body_bytes", 1024.0, 16_777_216.0),
    ("heartbeat_ms", 100.0, 60_000.0),
    ("limits.joint_limit_rad", 0.01, 3.2),
    ("limits.gamma_limit_nm", 0.01, 100.0),
    ("limits.velocity_limit_rad_s", 0.01, 100.0),
    ("limits.hold_s", 0.0, 10.0),
    ("limits.ramp_s", 0.002, 10.0),
    ("limits.hold_v_max", 0.0, 10.0),
    ("limits.max_overrun_streak", 1.0, 10_000.0),
    ("bookings.horizon_days", 1.0, 366.0),
    ("bookings.max_upcoming", 1.0, 1000.0),
    ("storage.retention_days", 1.0, 36_500.0),
    ("storage.min_free_mb", 0.0, 1_048_576.0),
    ("storage.reserve_mb", 0.0, 1_048_576.0),
    ("storage.quota_mb_per_owner", 0.0, 1_048_576.0),
    ("storage.camera_record_fps", 1.0, 30.0),
    ("storage.camera_mb_per_run", 0.0, 16_384.0),
    ("http.header_timeout_s", 1.0, 3600.0),
    ("http.body_timeout_s", 1.0, 3600.0),
    ("rigs[].spin_us", 0.0, 500.0),
    ("rigs[].silence_ms", 10.0, 1000.0),
    ("rigs[].applied_tolerance_mv", 1.0, 2000.0),
    ("rigs[].camera_fps", 1.0, 30.0),
];

/// What a key takes beyond a range.
const OTHERS: &[(&str, &str)] = &[
    ("rt_priority", "an integer, 0 (off) or in [1, 99]"),
    ("rigs[].cpu", "an integer, a CPU of this machine (0 is the first)"),
];

/// Every error in `e`, one per line.
pub(super) fn describe(e: &figment::Error) -> String {
    e.clone().into_iter().map(|e| one(&e)).collect::<Vec<_>>().join("\n")
}

fn one(e: &figment::Error) -> String {
    let from_env = e.metadata.as_ref().is_some_and(|m| m.name.contains("environment"));
    let key = if from_env { format!("RIG_GATEWAY_{}", e.path.join("__").to_uppercase()) } else { doc_key(&e.path) };
    let source = match e.metadata.as_ref().and_then(|m| m.source.as_ref()) {
        Some(figment::Source::File(p)) => format!(" (in {})", p.display()),
        _ => String::new(),
    };
    let pattern = rig_pattern(&e.path);
    let wanted = |expected: &str| -> String {
        if let Some((_, lo, hi)) = RANGES.iter().find(|(k, ..)| *k == pattern) {
            let what = if is_integer(expected) { "an integer" } else { "a number" };
            return format!("{what} in [{lo}, {hi}]");
        }
        if let Some((_, what)) = OTHERS.iter().find(|(k, _)| *k == pattern) {
            return (*what).to_string();
        }
        words(expected)
    };
    // A file that is not TOML at all has no key to name.
    let at = if key.is_empty() { source.trim_start().to_string() } else { format!("{key}{source}") };
    let at = if at.is_empty() { String::new() } else { format!(" {at}") };
    match &e.kind {
        Kind::InvalidType(actual, expected) | Kind::InvalidValue(actual, expected) => {
            format!("configuration:{at}: must be {}, got {}", wanted(expected), got(actual, expected, from_env))
        }
        other => format!("configuration:{at}: {other}"),
    }
}

/// `["rigs", "0", "cpu"]` -> `rigs[0].cpu`.
fn doc_key(path: &[String]) -> String {
    key_with(path, |i| format!("[{i}]"))
}

/// `["rigs", "0", "cpu"]` -> `rigs[].cpu`, as [`RANGES`] names it.
fn rig_pattern(path: &[String]) -> String {
    key_with(path, |_| "[]".to_string())
}

/// The dotted key, an index written by `index`.
fn key_with(path: &[String], index: impl Fn(&str) -> String) -> String {
    let mut out = String::new();
    for p in path {
        if !p.is_empty() && p.chars().all(|c| c.is_ascii_digit()) && !out.is_empty() {
            out.push_str(&index(p));
        } else {
            if !out.is_empty() {
                out.push('.');
            }
            out.push_str(p);
        }
    }
    out
}

fn is_integer(expected: &str) -> bool {
    matches!(expected, "u8" | "u16" | "u32" | "u64" | "usize" | "i8" | "i16" | "i32" | "i64" | "isize")
        || expected.contains("integer")
}

/// serde's expected type in words.
fn words(expected: &str) -> String {
    match expected {
        e if is_integer(e) => "an integer".into(),
        "f32" | "f64" => "a number".into(),
        "a boolean" | "bool" => "true or false".into(),
        "a string" => "a string (in quotes)".into(),
        e if e.starts_with("a ") || e.starts_with("an ") || e.starts_with("one of") => e.to_string(),
        e if e.starts_with(['a', 'e', 'i', 'o', 'u']) => format!("an {e}"),
        e => format!("a {e}"),
    }
}

/// What the key got, in words. The quotes hint is for a number written in quotes in the
/// file (`batch_nice = "3"`); an environment variable's value has none.
fn got(a: &Actual, expected: &str, from_env: bool) -> String {
    let numeric = is_integer(expected) || matches!(expected, "f32" | "f64");
    match a {
        Actual::Str(s) if numeric && !from_env && s.trim().parse::<f64>().is_ok() => {
            format!("the string {s:?} (a number goes without quotes)")
        }
        Actual::Str(s) => format!("the string {s:?}"),
        // `1e3` is a float to TOML: written so (1000.0), not as the integer it looks like.
        Actual::Float(v) => format!("the number {v:?}"),
        Actual::Unsigned(v) => format!("the number {v}"),
        Actual::Signed(v) => format!("the number {v}"),
        Actual::Bool(v) => format!("the boolean {v}"),
        other => format!("a {other}"),
    }
}

#[cfg(test)]
mod tests {
    use super::RANGES;
    use crate::config::{Config, ServeArgs};
    use crate::testing::TempDir;

    fn refused(dir: &TempDir, toml: &str) -> (String, String) {
        std::fs::create_dir_all(&dir.0).expect("mkdir");
        let f = dir.0.join("gw.toml");
        std::fs::write(&f, toml).expect("write");
        let e = Config::load(&ServeArgs { config: Some(f.clone()), ..ServeArgs::default() }).expect_err(toml);
        (e.to_string(), f.display().to_string())
    }

    #[test]
    fn a_value_of_the_wrong_type_is_named_as_the_docs_name_it_with_what_it_takes() {
        let dir = TempDir::new("config-types");
        for (toml, want) in [
            (
                "batch_nice = \"3\"\n",
                "batch_nice (in F): must be an integer in [0, 19], got the string \"3\" (a number goes without quotes)",
            ),
            (
                "[[rigs]]\nid = \"a\"\ncpu = \"one\"\n",
                "rigs[0].cpu (in F): must be an integer, a CPU of this machine (0 is the first), got the string \"one\"",
            ),
            ("[storage]\nretention_days = 1.5\n", "storage.retention_days (in F): must be an integer in [1, 36500], got the number 1.5"),
            (
                "[limits]\nhold_s = \"0.5\"\n",
                "limits.hold_s (in F): must be a number in [0, 10], got the string \"0.5\" (a number goes without quotes)",
            ),
            (
                "[[rigs]]\nid = \"a\"\n[[rigs]]\nid = \"b\"\nspin_us = true\n",
                "rigs[1].spin_us (in F): must be an integer in [0, 500], got the boolean true",
            ),
            ("listen = 8080\n", "listen (in F): must be a socket address, got the number 8080"),
            ("heartbeat_ms = 1e3\n", "heartbeat_ms (in F): must be an integer in [100, 60000], got the number 1000.0"),
            ("batch_nice = 99999999999999999999\n", "(in F): TOML parse error"),
        ] {
            let (e, f) = refused(&dir, toml);
            let want = format!("configuration: {}", want.replace('F', &f));
            assert!(e.starts_with(&want), "{toml:?}:\n got  {e}\n want {want}");
            assert!(!e.contains("default."), "no profile in the key: {e}");
        }
    }

    #[test]
    fn every_range_named_is_the_range_its_check_enforces() {
        let dir = TempDir::new("config-ranges");
        for (key, lo, hi) in RANGES {
            let v = if hi.fract() == 0.0 { format!("{}", hi + 1.0) } else { format!("{}", hi * 2.0) };
            let toml = match key.split_once('.') {
                Some(("rigs[]", k)) => {
                    let extra = match k {
                        "spin_us" => "cpu = 0\n",
                        "silence_ms" | "applied_tolerance_mv" => "kind = \"udp\"\nnode = \"127.0.0.1:9\"\n",
                        _ => "",
                    };
                    format!("[[rigs]]\nid = \"r\"\n{extra}{k} = {v}\n")
                }
                Some((section, k)) => format!("[{section}]\n{k} = {v}\n"),
                None => format!("{key} = {v}\n"),
            };
            let (e, _) = refused(&dir, &toml);
            let named = key.replace("rigs[]", "rigs[0]");
            assert!(e.starts_with(&format!("{named}: must be ")), "{toml:?}: {e}");
            assert!(e.contains(&format!("[{lo}, {hi}]")), "{key}: the check says {e}, the table [{lo}, {hi}]");
        }
    }
}
