//! The layout's invariants, checked on the source itself (ARCHITECTURE.md names each one
//! and this test beside it). They read the code as text, like a reviewer would: a `crate::`
//! path is an import, comments do not count.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The floors of the server crate, bottom up: a module may use only modules on lower floors
/// (and its own). The crate root (`lib.rs`: `run`, `app`) stands above `http`.
const FLOORS: &[(&str, u8)] = &[
    ("time", 0),
    ("domain", 0),
    ("store", 1),
    ("auth", 2),
    ("booking", 2),
    ("dto", 3),
    ("config", 3),
    ("lti", 3),
    ("classes", 4),
    ("sample_schema", 4),
    ("workflow", 4),
    ("export", 5),
    ("live", 6),
    ("rig", 7),
    ("fleet", 7),
    ("jobs", 8),
    ("queryable", 9),
    ("state", 10),
    ("http", 11),
    ("cli", 13),
];
/// Items of the crate root and the floor they stand on.
const ROOT: &[&str] = &["run", "shutdown_signal", "app", "AppState", "SEND_BUFFER_BYTES"];
const ROOT_FLOOR: u8 = 12;

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("source folder") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a file without comments and without its `#[cfg(test)] mod tests` (tests may
/// reach anywhere).
fn code(text: &str) -> String {
    let body = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    body.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every `crate::NAME` in `code`.
fn crate_paths(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().last();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':' || c == '$') {
            continue; // e.g. `rig_proto::...` is not ours, nor `$crate::`
        }
        let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if !name.is_empty() {
            out.push(name);
        }
    }
    out
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The top-level module a file of `server/src` belongs to (`None` for the crate root).
fn module_of(file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src()).expect("under src");
    let first = rel.components().next()?.as_os_str().to_string_lossy().to_string();
    match first.as_str() {
        "lib.rs" | "main.rs" => None,
        f => Some(f.trim_end_matches(".rs").to_string()),
    }
}

#[test]
fn modules_use_only_the_floors_below_them() {
    let floors: BTreeMap<&str, u8> = FLOORS.iter().copied().collect();
    let floor = |m: &str| -> u8 {
        if ROOT.contains(&m) {
            return ROOT_FLOOR;
        }
        *floors.get(m).unwrap_or_else(|| panic!("module {m} has no floor: add it to FLOORS (and ARCHITECTURE.md)"))
    };
    let mut files = Vec::new();
    rs_files(&src(), &mut files);
    let mut bad = Vec::new();
    for f in &files {
        let Some(m) = module_of(f) else { continue };
        // Test code may reach anywhere: this file, the test support, and `tests.rs` modules.
        if m == "invariants" || m == "testing" || f.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let text = std::fs::read_to_string(f).expect("read");
        for used in crate_paths(&code(&text)) {
            if used != m && floor(&used) >= floor(&m) {
                bad.push(format!("{}: {m} (floor {}) uses {used} (floor {})", f.display(), floor(&m), floor(&used)));
            }
        }
    }
    bad.sort();
    bad.dedup();
    assert!(bad.is_empty(), "imports that run up or sideways:\n{}", bad.join("\n"));
}

/// The checker itself finds an upward import (so the test above can fail).
#[test]
fn the_floor_check_sees_imports_and_skips_comments_and_tests() {
    let text = "use crate::jobs::Jobs;\n// crate::http in a comment\nlet x = rig_proto::crate::no;\n\
                #[cfg(test)]\nmod tests { use crate::state; }";
    assert_eq!(crate_paths(&code(text)), vec!["jobs".to_string()]);
}

/// rt-core is pure computation plus the loop thread: no I/O crate, no async runtime, no
/// serialisation; the only OS calls are the loop thread's clock and scheduling.
#[test]
fn rt_core_does_no_io() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../rt-core");
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("rt-core manifest");
    let deps = manifest.split("[dependencies]").nth(1).expect("dependencies").split("\n[").next().unwrap_or("");
    for forbidden in ["tokio", "sqlx", "zenoh", "axum", "serde", "reqwest", "tracing", "hw", "server"] {
        assert!(
            !deps.lines().any(|l| l.trim_start().starts_with(&format!("{forbidden} "))
                || l.trim_start().starts_with(&format!("{forbidden}."))),
            "rt-core depends on {forbidden}"
        );
    }
    let mut files = Vec::new();
    rs_files(&root.join("src"), &mut files);
    for f in files {
        let text = code(&std::fs::read_to_string(&f).expect("read"));
        for io in ["std::fs", "std::net", "std::process", "File::", "TcpStream", "UdpSocket", "println!", "eprintln!"] {
            assert!(!text.contains(io), "{} uses {io}: rt-core does no I/O", f.display());
        }
    }
}

/// Every connection that can write the database is opened by the store's writer (and
/// `store/integrity.rs`, which checks or copies a file before the writer opens it, and
/// `store/checkpointer.rs`, which copies the log into the file and writes no row): the
/// accounts, sessions, bookings and the audit log write through the writer too
/// (`Store::write`).
#[test]
fn only_the_writer_opens_a_write_connection() {
    let mut files = Vec::new();
    rs_files(&src(), &mut files);
    let mut openers = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(src()).expect("under src").to_string_lossy().replace('\\', "/");
        if rel == "invariants.rs" {
            continue;
        }
        let text = code(&std::fs::read_to_string(f).expect("read"));
        if text.contains("connect_with(") || text.contains("SqlitePool::connect") {
            openers.push(rel);
        }
    }
    openers.sort();
    let mut allowed: Vec<String> = ["store/writer.rs", "store/db.rs", "store/integrity.rs", "store/checkpointer.rs"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    allowed.sort();
    for o in &openers {
        assert!(allowed.contains(o), "{o} opens a database connection outside the store's writer");
    }
    // store/db.rs opens the writer's first connection (then handed to the writer task) and
    // the read-only pool.
    let db = std::fs::read_to_string(src().join("store/db.rs")).expect("db.rs");
    assert!(db.contains(".read_only(true)"), "store/db.rs's pool must be read-only");
    // The checkpointer's connection copies the log into the database file and writes no
    // row: its only statement is a passive checkpoint.
    let cp = code(&std::fs::read_to_string(src().join("store/checkpointer.rs")).expect("checkpointer.rs"));
    let statements: Vec<&str> = cp.match_indices("sqlx::query").map(|(i, _)| &cp[i..]).collect();
    assert_eq!(statements.len(), 1, "the checkpointer runs one statement");
    assert!(
        statements[0].starts_with("sqlx::query(\"PRAGMA wal_checkpoint(PASSIVE)\")"),
        "the checkpointer's one statement is a passive checkpoint"
    );
    for w in [
        "execute(",
        "begin(",
        "raw_sql",
        "query_as",
        "query_scalar",
        "fetch(",
        "fetch_all(",
        "fetch_many(",
        "fetch_optional(",
    ] {
        assert!(!cp.contains(w), "the checkpointer must not call {w}");
    }
    // Its one fetch is the checkpoint's row, and it names no other SQL.
    assert_eq!(cp.matches("fetch_one(").count(), 1, "the checkpointer fetches one row, the checkpoint's");
    for verb in ["INSERT", "UPDATE", "DELETE", "CREATE", "DROP", "ALTER", "REPLACE", "VACUUM", "ATTACH"] {
        assert!(!cp.to_uppercase().contains(verb), "the checkpointer must not say {verb}");
    }
}

/// The quoted names in the first `open`...`close` after `marker` in `text`.
fn quoted_list(text: &str, marker: &str, close: char) -> Vec<String> {
    let start = text.find(marker).unwrap_or_else(|| panic!("{marker:?} not found")) + marker.len();
    let body = &text[start..start + text[start..].find(close).expect("closing bracket")];
    body.split(',')
        .map(|s| s.trim().trim_matches(|c| c == '\'' || c == '"').to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

/// The seven signals have one order, rt-core's `Sample::SIGNALS`; the stored layouts 1 and 2,
/// the dashboard and the Python client follow it.
#[test]
fn one_signal_order_everywhere() {
    let want: Vec<String> = rt_core::sample::Sample::SIGNALS.iter().map(|s| s.to_string()).collect();
    // Layouts 1 and 2 of the stored blocks are on disk: a reorder must never change them
    // silently.
    let layout1 = ["theta_t_ref", "theta_m_ref", "theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage"];
    assert_eq!(want, layout1, "Sample::SIGNALS is stored as layout 1: a new order needs a new layout");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let architecture = std::fs::read_to_string(root.join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    assert!(
        architecture.contains(&format!("SIGNALS = {layout1:?}")),
        "ARCHITECTURE.md's numpy recipe names the signals in their stored order"
    );
    let js = std::fs::read_to_string(root.join("web-ui/js/plot.js")).expect("plot.js");
    assert_eq!(quoted_list(&js, "export const SIGNALS = [", ']'), want, "web-ui/js/plot.js SIGNALS");
    let py = std::fs::read_to_string(root.join("clients/python/src/rig_gateway/samples.py")).expect("samples.py");
    assert_eq!(quoted_list(&py, "SIGNALS = (", ')'), want, "the Python client's SIGNALS");
}

/// README.md shows the dashboard's screenshots: each one it shows is in docs/screenshots/ as
/// a real PNG, each there is shown, and they are the ones the browser test writes there
/// (`DOCS` in tests/browser/dashboard.py; docs/screenshots/refresh.sh runs it).
#[test]
fn the_readmes_screenshots_are_the_ones_the_browser_test_writes() {
    use std::collections::BTreeSet;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    let shown: BTreeSet<String> = readme
        .split("](docs/screenshots/")
        .skip(1)
        .map(|s| s[..s.find(')').expect("closing parenthesis")].to_string())
        .collect();
    let dir = root.join("docs/screenshots");
    let files: BTreeSet<String> = std::fs::read_dir(&dir)
        .expect("docs/screenshots")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    assert_eq!(shown, files, "README.md's screenshots against docs/screenshots/");
    let py = std::fs::read_to_string(root.join("tests/browser/dashboard.py")).expect("dashboard.py");
    let written: BTreeSet<String> = quoted_list(&py, "DOCS = [", ']').into_iter().map(|n| n + ".png").collect();
    assert_eq!(written, files, "dashboard.py's DOCS against docs/screenshots/");
    for f in &files {
        let bytes = std::fs::read(dir.join(f)).expect("screenshot");
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 5_000, "{f} is not a screenshot");
    }
}
