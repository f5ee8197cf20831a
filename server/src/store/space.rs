//! Disk space: the free-space watermark, what admitted records still need, and the reserve.
//!
//! Why: a record that cannot be written is worse than one that was never started, so the
//! gateway refuses (507) a submission whose record would not fit above the watermark, counting
//! the space promised to records already admitted and not yet finished. Something else can
//! still fill the disk (another program, a student's copy of the database); for that day a
//! small reserve file sits in the data directory, and the writer deletes it at the first
//! "disk full" so that the failing experiments can still be recorded as failed (the status,
//! not the samples). It is put back once there is room again.

use std::ffi::CString;
use std::io;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// Bytes a stored sample costs in the database at most: 76 bytes of data in layout 1, plus
/// its share of the block row and the B-tree pages (measured: see BENCHMARKS.md, "Storage
/// figures"). A layout-2 block (every batch run's, `blocks.rs`) takes about 56, so this
/// promises more room than it uses.
pub const BYTES_PER_SAMPLE: u64 = 80;
/// Bytes an experiment's rows cost besides its samples (request, history, metrics).
pub const BYTES_PER_RECORD: u64 = 8 * 1024;
/// The reserve file's name in the data directory.
pub const RESERVE_FILE: &str = "reserve.bin";

/// What a record of `samples` samples needs on disk.
pub fn record_bytes(samples: u64) -> u64 {
    samples.saturating_mul(BYTES_PER_SAMPLE).saturating_add(BYTES_PER_RECORD)
}

/// Free bytes for an unprivileged writer on the filesystem holding `dir`.
pub fn free_bytes(dir: &Path) -> io::Result<u64> {
    let c = CString::new(dir.as_os_str().as_bytes()).map_err(|_| io::Error::from(io::ErrorKind::InvalidInput))?;
    // SAFETY: `c` is a valid NUL-terminated path and `s` a properly sized out-parameter.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok((s.f_bavail as u64).saturating_mul(s.f_frsize as u64))
}

/// Why a record was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NoSpace {
    pub needed: u64,
    pub free: u64,
    pub promised: u64,
    pub watermark: u64,
}

impl std::fmt::Display for NoSpace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mb = |b: u64| b as f64 / 1e6;
        write!(
            f,
            "not enough free space to record this experiment: it needs {:.1} MB; the data directory has {:.1} MB \
             free, {:.1} MB of it promised to experiments already queued or running, and {:.1} MB must stay free \
             (storage.min_free_mb)",
            mb(self.needed),
            mb(self.free),
            mb(self.promised),
            mb(self.watermark)
        )
    }
}

/// The data directory's space accounting (one per store).
#[derive(Debug)]
pub struct Space {
    dir: PathBuf,
    watermark: u64,
    reserve_bytes: u64,
    promised: AtomicU64,
    reserve_present: AtomicBool,
}

/// Space promised to one admitted record, given back when it is dropped (the job ended).
#[derive(Debug)]
pub struct Ticket {
    space: Arc<Space>,
    bytes: u64,
}

impl Drop for Ticket {
    fn drop(&mut self) {
        self.space.promised.fetch_sub(self.bytes, Ordering::AcqRel);
    }
}

impl Ticket {
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

impl Space {
    pub fn new(dir: &Path, watermark: u64, reserve_bytes: u64) -> Arc<Self> {
        Arc::new(Self {
            dir: dir.to_path_buf(),
            watermark,
            reserve_bytes,
            promised: AtomicU64::new(0),
            reserve_present: AtomicBool::new(dir.join(RESERVE_FILE).is_file()),
        })
    }

    pub fn free(&self) -> io::Result<u64> {
        free_bytes(&self.dir)
    }
    pub fn watermark(&self) -> u64 {
        self.watermark
    }
    pub fn promised(&self) -> u64 {
        self.promised.load(Ordering::Acquire)
    }
    pub fn reserve_present(&self) -> bool {
        self.reserve_present.load(Ordering::Acquire)
    }

    /// Below the watermark now (health says so).
    pub fn low(&self) -> Option<u64> {
        match self.free() {
            Ok(f) if f < self.watermark => Some(f),
            _ => None,
        }
    }

    /// Promises `bytes` to a new record if they fit above the watermark with everything
    /// promised so far.
    pub fn admit(self: &Arc<Self>, bytes: u64) -> Result<Ticket, NoSpace> {
        let free = self.free().unwrap_or(0);
        let promised = self.promised();
        if free < self.watermark.saturating_add(promised).saturating_add(bytes) {
            return Err(NoSpace { needed: bytes, free, promised, watermark: self.watermark });
        }
        Ok(self.promise(bytes))
    }

    /// Promises without checking (records found queued at start-up are resumed as they are).
    pub fn promise(self: &Arc<Self>, bytes: u64) -> Ticket {
        self.promised.fetch_add(bytes, Ordering::AcqRel);
        Ticket { space: self.clone(), bytes }
    }

    /// Whether a record of `bytes` can be written now (checked again when a run starts: the
    /// disk may have filled since it was admitted).
    pub fn fits_now(&self, bytes: u64) -> Result<(), NoSpace> {
        let free = self.free().unwrap_or(0);
        if free < self.watermark.saturating_add(bytes) {
            return Err(NoSpace { needed: bytes, free, promised: 0, watermark: self.watermark });
        }
        Ok(())
    }

    /// Puts the reserve file in place if it is missing and there is room for it above the
    /// watermark. Returns whether it is there.
    pub fn ensure_reserve(&self) -> bool {
        if self.reserve_bytes == 0 {
            return false;
        }
        let path = self.dir.join(RESERVE_FILE);
        if path.is_file() {
            self.reserve_present.store(true, Ordering::Release);
            return true;
        }
        match self.free() {
            Ok(f) if f >= self.watermark.saturating_add(self.reserve_bytes) => {}
            _ => return false,
        }
        let ok = allocate(&path, self.reserve_bytes).is_ok();
        if !ok {
            let _ = std::fs::remove_file(&path);
        }
        self.reserve_present.store(ok, Ordering::Release);
        ok
    }

    /// Deletes the reserve file (the disk is full). Returns whether there was one.
    pub fn release_reserve(&self) -> bool {
        let had = std::fs::remove_file(self.dir.join(RESERVE_FILE)).is_ok();
        self.reserve_present.store(false, Ordering::Release);
        had
    }
}

/// Writes a file of `bytes` really allocated blocks (not a sparse file).
fn allocate(path: &Path, bytes: u64) -> io::Result<()> {
    use std::os::unix::io::AsRawFd;
    let f = std::fs::File::create(path)?;
    // SAFETY: a valid open descriptor; posix_fallocate returns an errno, not -1.
    let rc = unsafe { libc::posix_fallocate(f.as_raw_fd(), 0, bytes as libc::off_t) };
    if rc != 0 {
        return Err(io::Error::from_raw_os_error(rc));
    }
    f.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn promises_add_up_and_are_given_back() {
        let dir = std::env::temp_dir();
        let free = free_bytes(&dir).unwrap();
        assert!(free > 0);
        let s = Space::new(&dir, free / 2, 0);
        let t = s.admit(free / 8).unwrap();
        assert_eq!(s.promised(), free / 8);
        // A second promise that would cross the watermark with the first is refused.
        let e = s.admit(free / 2).unwrap_err();
        assert_eq!(e.promised, free / 8);
        assert!(e.to_string().contains("storage.min_free_mb"), "{e}");
        drop(t);
        assert_eq!(s.promised(), 0);
        assert_eq!(record_bytes(30_000), 30_000 * BYTES_PER_SAMPLE + BYTES_PER_RECORD);
    }
}
