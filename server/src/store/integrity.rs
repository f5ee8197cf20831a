//! What the gateway checks before it touches a database file, and the online backup.
//!
//! A data directory may hold a file that is not ours: another program's database, a damaged
//! copy, a half-restored backup. Opening it as ours would migrate or overwrite it, so the
//! gateway refuses to start with a message saying what it found; it never deletes or rewrites
//! such a file. Our databases carry SQLite's `application_id` [`APPLICATION_ID`] ("RGGW").

use std::io::Read;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{ConnectOptions, Connection, Row, SqliteConnection};

/// SQLite `PRAGMA application_id` of a rig-gateway database ("RGGW").
pub const APPLICATION_ID: i32 = 0x5247_4757;

/// Why a database file is refused.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error("{path}: not an SQLite database (it starts with {head:?}); refusing to touch it: move it away or choose another --data-dir")]
    NotSqlite { path: PathBuf, head: String },
    #[error("{path}: the database of another program (application_id {id:#x}, tables {tables:?}); refusing to touch it: choose another --data-dir")]
    Foreign { path: PathBuf, id: i32, tables: Vec<String> },
    #[error("{path}: the database is damaged ({problem}); refusing to start on it: restore a backup (rig-gateway backup) or move it away")]
    Damaged { path: PathBuf, problem: String },
    #[error("{path}: {source}")]
    Db { path: PathBuf, source: sqlx::Error },
}

/// Checks an existing database file before it is opened for writing: an SQLite file,
/// undamaged (`PRAGMA quick_check`), and ours or empty. A missing file is fine (it will be
/// created).
pub async fn check(path: &Path) -> Result<(), Refusal> {
    let Ok(mut f) = std::fs::File::open(path) else { return Ok(()) };
    let mut head = [0u8; 16];
    let n = f.read(&mut head).unwrap_or(0);
    if n == 0 {
        return Ok(()); // an empty file is an empty database to SQLite
    }
    if n < 16 || &head != b"SQLite format 3\0" {
        let head = String::from_utf8_lossy(&head[..n]).into_owned();
        return Err(Refusal::NotSqlite { path: path.into(), head });
    }
    let db = |source| Refusal::Db { path: path.into(), source };
    let opts = SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))
        .map_err(db)?
        .read_only(true)
        .disable_statement_logging();
    let mut conn = SqliteConnection::connect_with(&opts).await.map_err(|e| damaged_or(path, e))?;
    let id: i32 =
        sqlx::query_scalar("PRAGMA application_id").fetch_one(&mut conn).await.map_err(|e| damaged_or(path, e))?;
    let tables: Vec<String> = sqlx::query("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
        .fetch_all(&mut conn)
        .await
        .map_err(|e| damaged_or(path, e))?
        .iter()
        .map(|r| r.get(0))
        .collect();
    let ours = id == APPLICATION_ID || (id == 0 && tables.iter().any(|t| t == "_sqlx_migrations"));
    if !(ours || (id == 0 && tables.is_empty())) {
        return Err(Refusal::Foreign { path: path.into(), id, tables });
    }
    let t0 = Instant::now();
    let problems: Vec<String> =
        sqlx::query_scalar("PRAGMA quick_check(3)").fetch_all(&mut conn).await.map_err(|e| damaged_or(path, e))?;
    tracing::debug!(ms = t0.elapsed().as_millis() as u64, "quick_check");
    if problems != ["ok"] {
        return Err(Refusal::Damaged { path: path.into(), problem: problems.join("; ") });
    }
    let _ = conn.close().await;
    Ok(())
}

fn damaged_or(path: &Path, e: sqlx::Error) -> Refusal {
    match super::fault::Fault::of(&e) {
        super::fault::Fault::Corrupt => Refusal::Damaged { path: path.into(), problem: e.to_string() },
        _ => Refusal::Db { path: path.into(), source: e },
    }
}

/// A finished backup.
#[derive(Debug)]
pub struct Backup {
    pub path: PathBuf,
    pub bytes: u64,
    pub seconds: f64,
}

/// Why a backup failed.
#[derive(Debug, thiserror::Error)]
pub enum BackupError {
    #[error("{0}: already exists; give a new file name")]
    Exists(PathBuf),
    #[error("{0}: no database to back up")]
    NoDatabase(PathBuf),
    #[error(transparent)]
    Refused(#[from] Refusal),
    #[error("backup: {0}")]
    Db(#[from] sqlx::Error),
    #[error("backup: {0}")]
    Io(#[from] std::io::Error),
    #[error("backup: the copy does not check out ({0}); it was removed")]
    Bad(String),
}

/// Copies the database at `db` to `to`, consistently, while the gateway may be writing:
/// `VACUUM INTO` reads one snapshot (a read transaction, which never blocks the writer in WAL
/// mode) into `to.partial`, which is checked, synced and renamed to `to` only when complete.
/// A copy interrupted (kill -9) leaves only the `.partial` file, never a `to` that looks
/// whole, and never touches the database.
pub async fn backup(db: &Path, to: &Path) -> Result<Backup, BackupError> {
    if to.exists() {
        return Err(BackupError::Exists(to.into()));
    }
    if !db.is_file() {
        return Err(BackupError::NoDatabase(db.into()));
    }
    check(db).await?;
    let t0 = Instant::now();
    let partial = PathBuf::from(format!("{}.partial", to.display()));
    let _ = std::fs::remove_file(&partial);
    // Created empty and private (0600) first: VACUUM INTO fills an empty file and keeps its mode.
    {
        use std::os::unix::fs::OpenOptionsExt;
        std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&partial)?;
    }
    let opts = SqliteConnectOptions::from_str(&format!("sqlite://{}", db.display()))?
        .read_only(true)
        .busy_timeout(std::time::Duration::from_secs(10))
        .disable_statement_logging();
    let mut conn = SqliteConnection::connect_with(&opts).await?;
    sqlx::query("VACUUM INTO ?").bind(partial.to_string_lossy().as_ref()).execute(&mut conn).await?;
    let _ = conn.close().await;
    // The copy must open and check out before it gets its real name.
    let copy = SqliteConnectOptions::from_str(&format!("sqlite://{}", partial.display()))?
        .read_only(true)
        .disable_statement_logging();
    let mut c = SqliteConnection::connect_with(&copy).await?;
    let ok: Vec<String> = sqlx::query_scalar("PRAGMA quick_check(1)").fetch_all(&mut c).await?;
    let _ = c.close().await;
    if ok != ["ok"] {
        let _ = std::fs::remove_file(&partial);
        return Err(BackupError::Bad(ok.join("; ")));
    }
    std::fs::File::open(&partial)?.sync_all()?;
    std::fs::rename(&partial, to)?;
    if let Some(parent) = to.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::File::open(parent)?.sync_all()?;
    }
    let bytes = std::fs::metadata(to)?.len();
    Ok(Backup { path: to.into(), bytes, seconds: t0.elapsed().as_secs_f64() })
}
