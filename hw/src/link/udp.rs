//! UDP: the node on the lab network, one frame per datagram. The socket is connected to the
//! node's address, so the kernel drops datagrams from anyone else.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Instant;

use super::{Link, MAX_FRAME};

/// A UDP link to one node.
#[derive(Debug)]
pub struct UdpLink {
    sock: UdpSocket,
    /// A datagram longer than any frame lands here first (and is reported truncated).
    scratch: [u8; 512],
}

impl UdpLink {
    /// Binds an ephemeral port on `local` (e.g. `127.0.0.1:0`, or `0.0.0.0:0` on a lab
    /// network) and connects it to the node.
    pub fn connect(local: SocketAddr, node: SocketAddr) -> io::Result<Self> {
        let sock = UdpSocket::bind(local)?;
        sock.connect(node)?;
        sock.set_nonblocking(true)?;
        Ok(Self { sock, scratch: [0; 512] })
    }

    /// Binds next to `node`: loopback for a loopback node, the unspecified address otherwise.
    pub fn to(node: SocketAddr) -> io::Result<Self> {
        let local: SocketAddr = match node {
            SocketAddr::V4(a) if a.ip().is_loopback() => "127.0.0.1:0".parse().expect("literal"),
            SocketAddr::V4(_) => "0.0.0.0:0".parse().expect("literal"),
            SocketAddr::V6(a) if a.ip().is_loopback() => "[::1]:0".parse().expect("literal"),
            SocketAddr::V6(_) => "[::]:0".parse().expect("literal"),
        };
        Self::connect(local, node)
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.sock.local_addr()
    }
}

impl Link for UdpLink {
    fn recv(&mut self, buf: &mut [u8; MAX_FRAME], deadline: Instant) -> io::Result<Option<usize>> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            if !super::wait_readable(self.sock.as_raw_fd(), left)? {
                continue;
            }
            match self.sock.recv(&mut self.scratch) {
                Ok(n) => {
                    let k = n.min(MAX_FRAME);
                    buf[..k].copy_from_slice(&self.scratch[..k]);
                    if n > MAX_FRAME {
                        // Longer than any frame: make sure it cannot decode (counted damaged).
                        buf[1] = 0xFF;
                    }
                    return Ok(Some(k));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => continue,
                // The node's port is closed (ICMP port unreachable on a connected socket), or
                // a signal: nothing came, keep waiting until the deadline.
                Err(e) if matches!(e.kind(), io::ErrorKind::ConnectionRefused | io::ErrorKind::Interrupted) => continue,
                Err(e) => return Err(e),
            }
        }
    }

    fn send(&mut self, frame: &[u8]) -> io::Result<()> {
        match self.sock.send(frame) {
            Ok(_) => Ok(()),
            // Nobody listens (yet): like a frame lost on the wire.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(e),
        }
    }
}
