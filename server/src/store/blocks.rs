//! Stored sample blocks: consecutive samples as fixed little-endian records, bit-exact
//! (NaN, signed zeros and subnormals survive). Layout 1 is 76 bytes per sample:
//!
//! ```text
//! t f64 | seq u64 | theta_t_ref f64 | theta_m_ref f64 | theta_m f64 | theta_t f64 |
//! theta_t_est f64 | gamma_c f64 | voltage f64 | flags u32
//! ```
//!
//! The numpy dtype for people who open the SQLite file themselves is in ARCHITECTURE.md.

use rt_core::sample::Sample;

/// Samples per stored block.
pub const BLOCK: usize = 1000;
/// Bytes per sample in a layout-1 block.
pub const RECORD: usize = 76;
/// The layout this build writes (column `sample_blocks.layout`).
pub const LAYOUT: i64 = 1;

/// Appends the records of a block to `out`.
pub fn decode(data: &[u8], out: &mut Vec<Sample>) {
    let f = |b: &[u8], i: usize| f64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
    for b in data.chunks_exact(RECORD) {
        let signals = std::array::from_fn(|i| f(b, 16 + 8 * i));
        let seq = u64::from_le_bytes(b[8..16].try_into().expect("8 bytes"));
        let flags = u32::from_le_bytes(b[72..76].try_into().expect("4 bytes"));
        out.push(Sample::from_signals(f(b, 0), seq, signals, flags));
    }
}

/// One sample's record, with `flags` as given.
fn record(s: &Sample, flags: u32) -> [u8; RECORD] {
    let mut r = [0u8; RECORD];
    r[0..8].copy_from_slice(&s.t.to_le_bytes());
    r[8..16].copy_from_slice(&s.seq.to_le_bytes());
    for (i, x) in s.signals().into_iter().enumerate() {
        r[16 + 8 * i..24 + 8 * i].copy_from_slice(&x.to_le_bytes());
    }
    r[72..76].copy_from_slice(&flags.to_le_bytes());
    r
}

/// Encodes samples as one block.
pub fn encode(samples: &[Sample]) -> Vec<u8> {
    let mut v = Vec::with_capacity(samples.len() * RECORD);
    for s in samples {
        v.extend_from_slice(&record(s, s.flags));
    }
    v
}

/// A batch of one record's consecutive samples made ready for the writer by its producer
/// (issue 30: encoding and hashing were half of the one writer's time on a batch job, and
/// the writer is the path every job waits on): the blocks in layout 1, and, from a
/// producer that hashed every sample it sent from the record's first, the digest state
/// after this batch.
#[derive(Debug, Clone)]
pub struct Batch {
    /// The last sample's seq plus one (a realtime record may skip seqs within a batch).
    pub next_seq: u64,
    /// Blocks of up to [`BLOCK`] samples: (first seq, count, layout-1 bytes).
    pub blocks: Vec<(u64, usize, Vec<u8>)>,
    /// The record's digest over its samples up to this batch's last, if the producer kept
    /// it; else the writer hashes the batch onto what it has.
    pub digest: Option<Digest>,
    /// The samples themselves, kept only when the writer must hash them.
    pub samples: Vec<Sample>,
    /// How many batches its producer sent before this one (a hashed batch's digest is the
    /// record's only if the writer stored all of those).
    pub index: u64,
}

impl Batch {
    /// A batch the writer hashes itself (an out-of-order sender, a test).
    pub fn unhashed(samples: Vec<Sample>) -> Self {
        let mut b = Self::encoded(&samples);
        b.samples = samples;
        b
    }

    /// A batch hashed onto `running` (the producer's digest of the `index` batches it sent
    /// before).
    pub fn hashed(samples: &[Sample], running: &mut Digest, index: u64) -> Self {
        running.update(samples);
        let mut b = Self::encoded(samples);
        b.digest = Some(running.clone());
        b.index = index;
        b
    }

    /// The first sample's seq (0 for an empty batch).
    pub fn first_seq(&self) -> u64 {
        self.blocks.first().map_or(0, |b| b.0)
    }

    /// Samples in the batch.
    pub fn count(&self) -> usize {
        self.blocks.iter().map(|b| b.1).sum()
    }

    fn encoded(samples: &[Sample]) -> Self {
        Self {
            next_seq: samples.last().map_or(0, |s| s.seq + 1),
            blocks: samples.chunks(BLOCK).map(|c| (c[0].seq, c.len(), encode(c))).collect(),
            digest: None,
            samples: Vec::new(),
            index: 0,
        }
    }
}

/// Flags a digest leaves out: the host's timing (a tick that woke late), which no replay
/// can reproduce and which does not change the physics.
pub const DIGEST_MASK: u32 = !rt_core::sample::flags::OVERRUN;

/// A record's digest: SHA-256 over its samples in the block layout, in order, with the
/// timing flag cleared; `sha256:` and 64 hex digits.
#[derive(Debug, Clone, Default)]
pub struct Digest(sha2::Sha256);

impl Digest {
    pub fn update(&mut self, samples: &[Sample]) {
        use sha2::Digest as _;
        for s in samples {
            self.0.update(record(s, s.flags & DIGEST_MASK));
        }
    }
    pub fn finish(self) -> String {
        use sha2::Digest as _;
        let h = self.0.finalize();
        let mut out = String::with_capacity(71);
        out.push_str("sha256:");
        for b in h {
            out.push_str(&format!("{b:02x}"));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_round_trip_bit_for_bit() {
        let s: Vec<Sample> = (0..7)
            .map(|k| Sample {
                t: k as f64 * 0.002,
                seq: k,
                theta_t_ref: -0.0,
                theta_m_ref: f64::NAN,
                theta_m: 1.0 / 3.0,
                theta_t: -1e-300,
                theta_t_est: f64::INFINITY,
                gamma_c: 2.5,
                voltage: -10.0,
                flags: 0xdead_beef,
            })
            .collect();
        let b = encode(&s);
        assert_eq!(b.len(), 7 * RECORD);
        let mut out = Vec::new();
        decode(&b, &mut out);
        let bits = |x: &Sample| {
            [x.t, x.theta_t_ref, x.theta_m_ref, x.theta_m, x.theta_t, x.theta_t_est, x.gamma_c, x.voltage]
                .map(f64::to_bits)
        };
        for (a, b) in s.iter().zip(&out) {
            assert_eq!(bits(a), bits(b));
            assert_eq!((a.seq, a.flags), (b.seq, b.flags));
        }
    }
}
