//! A pseudo-terminal for the emulator's serial mode: the emulator keeps the master side, and
//! a symlink at the path the user gave points at the slave side, which the gateway opens as
//! a serial port (`kind = "serial"`, `device = PATH`). The emulator also holds the slave
//! open, so the master never reads EIO while no gateway is attached; a gateway flushes
//! whatever queued when it opens the port.

use std::ffi::CStr;
use std::fs::File;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};

/// The master side of a pty and the symlink to its slave.
#[derive(Debug)]
pub struct Pty {
    pub master: File,
    _slave: OwnedFd,
    pub slave_path: PathBuf,
    link: PathBuf,
}

fn check(rc: libc::c_int) -> io::Result<libc::c_int> {
    if rc < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(rc)
    }
}

impl Pty {
    /// Opens a pty pair in raw mode, the master non-blocking, and links `link` to the slave
    /// (replacing an old symlink there, never a regular file).
    pub fn open(link: &Path) -> io::Result<Self> {
        // SAFETY: plain libc calls on fds this function owns; ptsname_r writes within `name`.
        unsafe {
            let m = check(libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY))?;
            let master = OwnedFd::from_raw_fd(m);
            check(libc::grantpt(m))?;
            check(libc::unlockpt(m))?;
            let mut name = [0 as libc::c_char; 128];
            if libc::ptsname_r(m, name.as_mut_ptr(), name.len()) != 0 {
                return Err(io::Error::last_os_error());
            }
            let slave_path = PathBuf::from(CStr::from_ptr(name.as_ptr()).to_string_lossy().into_owned());
            let cpath =
                std::ffi::CString::new(slave_path.as_os_str().as_encoded_bytes()).expect("no NUL in a pty name");
            let s = check(libc::open(cpath.as_ptr(), libc::O_RDWR | libc::O_NOCTTY))?;
            let slave = OwnedFd::from_raw_fd(s);
            for fd in [m, s] {
                let mut t: libc::termios = std::mem::zeroed();
                check(libc::tcgetattr(fd, &mut t))?;
                libc::cfmakeraw(&mut t);
                check(libc::tcsetattr(fd, libc::TCSANOW, &t))?;
            }
            let fl = check(libc::fcntl(m, libc::F_GETFL))?;
            check(libc::fcntl(m, libc::F_SETFL, fl | libc::O_NONBLOCK))?;
            match std::fs::symlink_metadata(link) {
                Ok(md) if md.file_type().is_symlink() => std::fs::remove_file(link)?,
                Ok(_) => {
                    return Err(io::Error::new(
                        io::ErrorKind::AlreadyExists,
                        format!("{} exists and is not a symlink", link.display()),
                    ))
                }
                Err(_) => {}
            }
            std::os::unix::fs::symlink(&slave_path, link)?;
            Ok(Self { master: File::from(master), _slave: slave, slave_path, link: link.to_path_buf() })
        }
    }

    /// Waits up to `timeout` for the master to be readable.
    pub fn wait_readable(&self, timeout: std::time::Duration) -> io::Result<bool> {
        crate::link::wait_readable(self.master.as_raw_fd(), timeout)
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}
