//! Storage faults, classified, and the store's health as the writer last saw it.
//!
//! SQLite reports a full disk, an I/O error, a read-only file or a busy lock as result codes;
//! the writer sorts every failure into a [`Fault`] so that the API answers each one the same
//! way everywhere (507 for a full disk, 503 for the others), the experiment a lost write
//! belongs to fails with the same cause (`storage: disk full`), and `/metrics` counts them.
//! The fault stays set until a later write commits: that is how the gateway heals without a
//! restart (the writer probes by itself while a fault is set).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// What kind of storage failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fault {
    /// SQLITE_FULL, ENOSPC, EDQUOT: the filesystem has no room.
    Full,
    /// SQLITE_IOERR and other operating-system errors.
    Io,
    /// SQLITE_READONLY, SQLITE_PERM, SQLITE_CANTOPEN: the file cannot be written.
    ReadOnly,
    /// SQLITE_BUSY, SQLITE_LOCKED: another connection holds a lock past the busy timeout.
    Busy,
    /// SQLITE_CORRUPT, SQLITE_NOTADB: the file is damaged.
    Corrupt,
    /// Anything else (a bug, a constraint).
    Other,
}

/// Every kind, for /metrics.
pub const ALL: [Fault; 6] = [Fault::Full, Fault::Io, Fault::ReadOnly, Fault::Busy, Fault::Corrupt, Fault::Other];

impl Fault {
    /// The label in /metrics and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Io => "io",
            Self::ReadOnly => "read_only",
            Self::Busy => "busy",
            Self::Corrupt => "corrupt",
            Self::Other => "other",
        }
    }

    /// The cause as an experiment's error and a problem's detail say it.
    pub fn cause(self) -> &'static str {
        match self {
            Self::Full => "storage: disk full",
            Self::Io => "storage: I/O error",
            Self::ReadOnly => "storage: the database cannot be written (read-only or no permission)",
            Self::Busy => "storage: the database stayed locked by another process",
            Self::Corrupt => "storage: the database file is damaged",
            Self::Other => "storage: a write failed",
        }
    }

    /// Worth another try soon, without waiting for an operator.
    pub fn transient(self) -> bool {
        self == Self::Busy
    }

    /// Sorts a failure.
    pub fn of(e: &sqlx::Error) -> Self {
        match e {
            sqlx::Error::Database(d) => {
                let code = d.code().and_then(|c| c.parse::<i32>().ok()).unwrap_or(0);
                Self::of_sqlite(code)
            }
            sqlx::Error::Io(io) => Self::of_io(io),
            sqlx::Error::PoolTimedOut => Self::Busy,
            _ => Self::Other,
        }
    }

    /// Sorts an SQLite (extended) result code.
    pub fn of_sqlite(code: i32) -> Self {
        match code & 0xff {
            13 => Self::Full,
            10 => Self::Io,
            8 | 3 | 14 => Self::ReadOnly,
            5 | 6 => Self::Busy,
            11 | 26 => Self::Corrupt,
            _ => Self::Other,
        }
    }

    /// Sorts an operating-system error.
    pub fn of_io(e: &std::io::Error) -> Self {
        match e.raw_os_error() {
            Some(libc::ENOSPC) | Some(libc::EDQUOT) => Self::Full,
            Some(libc::EROFS) | Some(libc::EACCES) | Some(libc::EPERM) => Self::ReadOnly,
            _ => Self::Io,
        }
    }
}

/// The fault the test hook's file names now, if any (`storage.fault_injection_file`: `full`,
/// `io`, `read_only` or `busy`); the writer fails on it and the checkpointer
/// copies nothing while it names one.
pub(crate) fn injected(inject: Option<&std::path::Path>) -> Option<Fault> {
    let text = std::fs::read_to_string(inject?).ok()?;
    match text.trim() {
        "full" => Some(Fault::Full),
        "io" => Some(Fault::Io),
        "read_only" => Some(Fault::ReadOnly),
        "busy" => Some(Fault::Busy),
        _ => None,
    }
}

/// The store's health: the fault set by the last failed write (cleared by the next commit)
/// and how many writes failed, per kind.
#[derive(Debug, Default)]
pub struct Health {
    current: Mutex<Option<(Fault, String)>>,
    errors: [AtomicU64; 6],
}

impl Health {
    pub fn set(&self, f: Fault, detail: String) {
        self.errors[ALL.iter().position(|x| *x == f).unwrap_or(5)].fetch_add(1, Ordering::Relaxed);
        *self.current.lock().expect("health lock") = Some((f, detail));
    }

    /// A write committed: whatever was wrong is over.
    pub fn clear(&self) -> Option<Fault> {
        self.current.lock().expect("health lock").take().map(|(f, _)| f)
    }

    /// The fault now, with SQLite's or the system's words for it.
    pub fn current(&self) -> Option<(Fault, String)> {
        self.current.lock().expect("health lock").clone()
    }

    /// Failed writes of each kind since the start.
    pub fn errors(&self) -> Vec<(Fault, u64)> {
        ALL.iter().zip(&self.errors).map(|(f, n)| (*f, n.load(Ordering::Relaxed))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqlite_and_system_codes_sort_into_kinds() {
        assert_eq!(Fault::of_sqlite(13), Fault::Full);
        assert_eq!(Fault::of_sqlite(10 | (4 << 8)), Fault::Io); // SQLITE_IOERR_FSYNC
        assert_eq!(Fault::of_sqlite(8), Fault::ReadOnly);
        assert_eq!(Fault::of_sqlite(5 | (1 << 8)), Fault::Busy);
        assert_eq!(Fault::of_sqlite(26), Fault::Corrupt);
        assert_eq!(Fault::of_sqlite(787), Fault::Other); // SQLITE_CONSTRAINT_FOREIGNKEY
        assert_eq!(Fault::of_io(&std::io::Error::from_raw_os_error(libc::ENOSPC)), Fault::Full);
        assert_eq!(Fault::of_io(&std::io::Error::from_raw_os_error(libc::EIO)), Fault::Io);
        let h = Health::default();
        h.set(Fault::Full, "database or disk is full".into());
        assert_eq!(h.current().map(|c| c.0), Some(Fault::Full));
        assert_eq!(h.clear(), Some(Fault::Full));
        assert_eq!(h.current(), None);
        assert_eq!(h.errors()[0], (Fault::Full, 1));
    }
}
