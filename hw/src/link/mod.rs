//! The transports to the I/O node, thin over the codec: each moves whole frames, one
//! datagram each over UDP ([`udp`]), COBS-framed over a serial line ([`serial`]). They
//! allocate nothing per frame, so the loop thread can call them on every tick.

pub mod serial;
pub mod udp;

use std::io;
use std::os::fd::RawFd;
use std::time::{Duration, Instant};

/// The largest frame of the protocol, bytes.
pub const MAX_FRAME: usize = rig_proto::MEASUREMENT_LEN;

/// A frame transport.
pub trait Link: Send {
    /// Waits until `deadline` for one frame and copies it into `buf`; `Ok(None)` when the
    /// deadline passed first. Bytes that cannot be a frame (too long) are still returned
    /// (truncated to `buf`), so the caller counts them as damaged.
    fn recv(&mut self, buf: &mut [u8; MAX_FRAME], deadline: Instant) -> io::Result<Option<usize>>;
    /// Sends one frame.
    fn send(&mut self, frame: &[u8]) -> io::Result<()>;
}

/// Waits up to `timeout` for `fd` to be readable, with the kernel's high-resolution timer
/// (`ppoll`): a socket's own receive timeout is rounded up to scheduler ticks (4 ms and
/// more), far too coarse for a 2 ms period.
pub fn wait_readable(fd: RawFd, timeout: Duration) -> io::Result<bool> {
    let ts = libc::timespec { tv_sec: timeout.as_secs() as libc::time_t, tv_nsec: timeout.subsec_nanos() as _ };
    let mut p = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
    // SAFETY: one valid pollfd and a valid timespec; no signal mask change.
    let rc = unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = io::Error::last_os_error();
        return if e.kind() == io::ErrorKind::Interrupted { Ok(false) } else { Err(e) };
    }
    Ok(rc > 0)
}
