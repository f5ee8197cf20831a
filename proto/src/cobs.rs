//! Consistent Overhead Byte Stuffing: a frame on the serial line is its COBS encoding
//! followed by one 0x00, so a receiver that joins mid-stream (or loses a byte) is back in
//! step at the next 0x00. Encoding `n` bytes gives at most `n + n / 254 + 1`.

/// Why a COBS block could not be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobsError {
    /// A 0x00 inside the block, or a code pointing past its end.
    Malformed,
    /// The output buffer is too small.
    Overflow,
}

/// The longest encoding of `n` bytes (without the delimiter).
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Encodes `src` into `dst` (no delimiter); the encoded length, or None if `dst` is short.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Option<usize> {
    let mut code_at = 0usize;
    let mut out = 1usize;
    let mut code = 1u8;
    if dst.is_empty() {
        return None;
    }
    for &b in src {
        if b == 0 {
            *dst.get_mut(code_at)? = code;
            code_at = out;
            out += 1;
            code = 1;
            if out > dst.len() {
                return None;
            }
        } else {
            *dst.get_mut(out)? = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                *dst.get_mut(code_at)? = code;
                code_at = out;
                out += 1;
                code = 1;
                if out > dst.len() {
                    return None;
                }
            }
        }
    }
    *dst.get_mut(code_at)? = code;
    Some(out)
}

/// Decodes one block (without its delimiter) into `dst`; the decoded length.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0usize;
    let mut out = 0usize;
    while i < src.len() {
        let code = src[i];
        if code == 0 {
            return Err(CobsError::Malformed);
        }
        let end = i + code as usize;
        if end > src.len() {
            return Err(CobsError::Malformed);
        }
        for &b in &src[i + 1..end] {
            if b == 0 {
                return Err(CobsError::Malformed);
            }
            *dst.get_mut(out).ok_or(CobsError::Overflow)? = b;
            out += 1;
        }
        i = end;
        if code != 0xFF && i < src.len() {
            *dst.get_mut(out).ok_or(CobsError::Overflow)? = 0;
            out += 1;
        }
    }
    Ok(out)
}

/// Collects serial bytes into blocks: push bytes, and at each 0x00 get the block before it.
/// A block longer than `N` is dropped whole (and counted), never split.
#[derive(Debug)]
pub struct Accumulator<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflowed: bool,
    /// Blocks dropped for being longer than `N`.
    pub overflows: u32,
}

impl<const N: usize> Default for Accumulator<N> {
    fn default() -> Self {
        Self { buf: [0; N], len: 0, overflowed: false, overflows: 0 }
    }
}

impl<const N: usize> Accumulator<N> {
    /// Feeds one byte; at a delimiter, the block it ends (possibly empty).
    pub fn push(&mut self, b: u8) -> Option<&[u8]> {
        if b == 0 {
            let n = self.len;
            self.len = 0;
            if core::mem::take(&mut self.overflowed) {
                self.overflows = self.overflows.saturating_add(1);
                return None;
            }
            return Some(&self.buf[..n]);
        }
        if self.len < N {
            self.buf[self.len] = b;
            self.len += 1;
        } else {
            self.overflowed = true;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(src: &[u8]) {
        let mut enc = [0u8; 700];
        let n = encode(src, &mut enc).unwrap();
        assert!(n <= max_encoded_len(src.len()));
        assert!(!enc[..n].contains(&0));
        let mut dec = [0u8; 600];
        let m = decode(&enc[..n], &mut dec).unwrap();
        assert_eq!(&dec[..m], src);
    }

    #[test]
    fn round_trips() {
        round(&[]);
        round(&[0]);
        round(&[0, 0]);
        round(&[1, 2, 0, 3]);
        let mut long = [0u8; 600];
        for (i, b) in long.iter_mut().enumerate() {
            *b = (i % 255 + 1) as u8;
        }
        round(&long[..253]);
        round(&long[..254]);
        round(&long[..255]);
        round(&long);
        long[300] = 0;
        round(&long);
    }

    #[test]
    fn known_vectors() {
        let mut enc = [0u8; 16];
        let n = encode(&[0x11, 0x22, 0x00, 0x33], &mut enc).unwrap();
        assert_eq!(&enc[..n], &[0x03, 0x11, 0x22, 0x02, 0x33]);
        let n = encode(&[0x00], &mut enc).unwrap();
        assert_eq!(&enc[..n], &[0x01, 0x01]);
    }

    #[test]
    fn accumulator_resyncs_and_drops_long_blocks() {
        let mut acc = Accumulator::<4>::default();
        for &b in &[9, 9, 9, 9, 9, 9] {
            assert!(acc.push(b).is_none());
        }
        assert!(acc.push(0).is_none(), "an over-long block is dropped");
        assert_eq!(acc.overflows, 1);
        acc.push(3);
        acc.push(7);
        assert_eq!(acc.push(0), Some(&[3u8, 7][..]));
    }
}
