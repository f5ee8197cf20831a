//! Serial (USB CDC, or a pseudo-terminal from the emulator): each frame COBS-encoded and
//! followed by a 0x00. A receiver that starts mid-stream or loses a byte resynchronises at the
//! next delimiter.

use std::io::{self, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use rig_proto::cobs::{self, Accumulator};
use serialport::{ClearBuffer, SerialPort, TTYPort};

use super::{Link, MAX_FRAME};

/// COBS blocks longer than this are dropped whole.
const BLOCK: usize = 64;

/// COBS framing over any byte stream (a serial port here; a pty in the emulator).
#[derive(Debug)]
pub struct Framer {
    acc: Accumulator<BLOCK>,
    /// Bytes read but not yet fed.
    pending: [u8; 256],
    at: usize,
    len: usize,
}

impl Default for Framer {
    fn default() -> Self {
        Self { acc: Accumulator::default(), pending: [0; 256], at: 0, len: 0 }
    }
}

impl Framer {
    /// Feeds pending bytes until a block completes; decodes it into `buf`. A block that is
    /// not valid COBS comes back as one undecodable byte (the caller counts it damaged).
    pub fn next_frame(&mut self, buf: &mut [u8; MAX_FRAME]) -> Option<usize> {
        while self.at < self.len {
            let b = self.pending[self.at];
            self.at += 1;
            if let Some(block) = self.acc.push(b) {
                if block.is_empty() {
                    continue;
                }
                return Some(match cobs::decode(block, buf) {
                    Ok(n) => n,
                    Err(_) => {
                        buf[0] = 0;
                        1
                    }
                });
            }
        }
        None
    }

    /// Room to read into (call only when [`Framer::next_frame`] returned `None`).
    pub fn space(&mut self) -> &mut [u8] {
        self.at = 0;
        self.len = 0;
        &mut self.pending
    }

    pub fn filled(&mut self, n: usize) {
        self.at = 0;
        self.len = n;
    }

    /// Encodes one frame with its delimiter into `out`; returns the length.
    pub fn encode(frame: &[u8], out: &mut [u8; cobs::max_encoded_len(MAX_FRAME) + 1]) -> usize {
        let n = cobs::encode(frame, out).expect("a frame fits its encoding buffer");
        out[n] = 0;
        n + 1
    }
}

/// A serial link to one node. The device is opened on the first receive, and again after it
/// failed (a USB CDC device unplugged and plugged back): while it is missing the link just
/// has no frames, which the backend reports as an offline or silent node.
#[derive(Debug)]
pub struct SerialLink {
    path: std::path::PathBuf,
    port: Option<TTYPort>,
    framer: Framer,
}

impl SerialLink {
    /// Opens `path` now (115 200 baud, 8N1, raw; a USB CDC device ignores the rate) and
    /// drops whatever was waiting in it.
    pub fn open(path: &Path) -> io::Result<Self> {
        let mut l = Self::lazy(path);
        l.port = Some(Self::open_port(path)?);
        Ok(l)
    }

    /// A link that opens `path` when it first needs it.
    pub fn lazy(path: &Path) -> Self {
        Self { path: path.to_path_buf(), port: None, framer: Framer::default() }
    }

    fn open_port(path: &Path) -> io::Result<TTYPort> {
        let name =
            path.to_str().ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "device path is not UTF-8"))?;
        let port =
            serialport::new(name, 115_200).timeout(Duration::from_millis(10)).open_native().map_err(io::Error::from)?;
        port.clear(ClearBuffer::All).map_err(io::Error::from)?;
        Ok(port)
    }
}

impl Link for SerialLink {
    fn recv(&mut self, buf: &mut [u8; MAX_FRAME], deadline: Instant) -> io::Result<Option<usize>> {
        loop {
            if let Some(n) = self.framer.next_frame(buf) {
                return Ok(Some(n));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let port = match &mut self.port {
                Some(p) => p,
                None => match Self::open_port(&self.path) {
                    Ok(p) => self.port.insert(p),
                    Err(_) => {
                        // No device (yet): nothing arrives before the deadline.
                        std::thread::sleep(left);
                        return Ok(None);
                    }
                },
            };
            port.set_timeout(left).map_err(io::Error::from)?;
            match port.read(self.framer.space()) {
                Ok(0) => return Ok(None),
                Ok(n) => self.framer.filled(n),
                Err(e) if matches!(e.kind(), io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock) => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(_) => {
                    // The device went away: reopen it on a later receive.
                    self.port = None;
                    return Ok(None);
                }
            }
        }
    }

    fn send(&mut self, frame: &[u8]) -> io::Result<()> {
        let Some(port) = &mut self.port else { return Ok(()) };
        let mut out = [0u8; cobs::max_encoded_len(MAX_FRAME) + 1];
        let n = Framer::encode(frame, &mut out);
        port.write_all(&out[..n])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_framer_splits_a_stream_into_frames_and_resynchronises() {
        let m = rig_proto::Measurement { tick: 7, encoder: -3, ..Default::default() }.encode();
        let mut stream = vec![0x11, 0x22]; // the tail of a frame we joined late
        stream.push(0);
        for _ in 0..3 {
            let mut out = [0u8; cobs::max_encoded_len(MAX_FRAME) + 1];
            let n = Framer::encode(&m, &mut out);
            stream.extend_from_slice(&out[..n]);
        }
        let mut f = Framer::default();
        let mut got = Vec::new();
        let mut buf = [0u8; MAX_FRAME];
        for chunk in stream.chunks(5) {
            f.space()[..chunk.len()].copy_from_slice(chunk);
            f.filled(chunk.len());
            while let Some(n) = f.next_frame(&mut buf) {
                got.push(buf[..n].to_vec());
            }
        }
        assert_eq!(got.len(), 4);
        assert!(rig_proto::Frame::decode(&got[0]).is_err(), "the partial block is damaged");
        for g in &got[1..] {
            assert_eq!(g.as_slice(), &m[..]);
        }
    }
}
