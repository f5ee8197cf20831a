//! Stored sample blocks: consecutive samples, little-endian, bit-exact (NaN, signed zeros
//! and subnormals survive). A block row says which layout its bytes are in.
//!
//! Layout 1, 76 bytes per sample, every field:
//!
//! ```text
//! t f64 | seq u64 | theta_t_ref f64 | theta_m_ref f64 | theta_m f64 | theta_t f64 |
//! theta_t_est f64 | gamma_c f64 | voltage f64 | flags u32
//! ```
//!
//! Layout 2, 56 bytes per sample (issue 30: every stored byte is written twice, to the log
//! and to the database file, on the path every batch job waits on): `seq` runs on from the
//! row's `first_seq`, `t` is `seq * 0.002` (bit for bit, as rt-core makes it), and the flags,
//! nearly always one value for a whole block, are a block value plus exceptions:
//!
//! ```text
//! header: count u32 | flags u32 | exceptions u32 | 0 u32
//! count x (theta_t_ref f64 | theta_m_ref f64 | theta_m f64 | theta_t f64 | theta_t_est f64 |
//!          gamma_c f64 | voltage f64)
//! exceptions x (index u32 | flags u32), by index
//! ```
//!
//! The encoder writes layout 2 for every block whose samples fit it and layout 1 for any
//! other (a realtime record's skipped seq); readers take both. The numpy recipe for people
//! who open the SQLite file themselves is in ARCHITECTURE.md. A record's digest is over the
//! samples in layout 1 whatever layout they are stored in.

use rt_core::params::TS;
use rt_core::sample::Sample;

/// Samples per stored block.
pub const BLOCK: usize = 1000;
/// Bytes per sample in a layout-1 block.
pub const RECORD: usize = 76;
/// Layout 1: every field of every sample.
pub const LAYOUT_FULL: i64 = 1;
/// Layout 2: the signals, with `t` and `seq` implied and the flags sparse.
pub const LAYOUT_DENSE: i64 = 2;
/// Bytes of a layout-2 block's header, and per sample.
const DENSE_HEADER: usize = 16;
const DENSE_RECORD: usize = 56;

/// Why a stored block does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BlockError {
    #[error("layout {0} is not one this build reads (1 or 2)")]
    Layout(i64),
    #[error("a layout-{layout} block of {len} bytes is not whole")]
    Length { layout: i64, len: usize },
    #[error("a layout-2 block's flag exceptions must name samples in order below {count}, got {index}")]
    Exception { index: u32, count: u32 },
    #[error("the block holds {held} samples where its row says {row}")]
    Count { held: u64, row: i64 },
    #[error("a layout-2 block's reserved header word is {0}, not 0")]
    Reserved(u32),
    #[error("the block's first seq {0} is not its row's, or not a seq")]
    FirstSeq(i64),
}

/// Appends the samples of one stored block row: its `first_seq`, `count`, `layout` and
/// `data` columns. Nothing of a block that does not decode is appended.
pub fn decode(first_seq: i64, count: i64, layout: i64, data: &[u8], out: &mut Vec<Sample>) -> Result<(), BlockError> {
    let first = u64::try_from(first_seq).map_err(|_| BlockError::FirstSeq(first_seq))?;
    let start = out.len();
    let r = match layout {
        LAYOUT_FULL => decode_full(data, out).and_then(|()| match out.get(start) {
            Some(s) if s.seq != first => Err(BlockError::FirstSeq(first_seq)),
            _ => Ok(()),
        }),
        LAYOUT_DENSE => decode_dense(first, data, out),
        other => Err(BlockError::Layout(other)),
    };
    let held = (out.len() - start) as u64;
    let r =
        r.and_then(
            |()| if i64::try_from(held) == Ok(count) { Ok(()) } else { Err(BlockError::Count { held, row: count }) },
        );
    if r.is_err() {
        out.truncate(start);
    }
    r
}

fn f64_at(b: &[u8], i: usize) -> f64 {
    f64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"))
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"))
}

fn decode_full(data: &[u8], out: &mut Vec<Sample>) -> Result<(), BlockError> {
    if !data.len().is_multiple_of(RECORD) {
        return Err(BlockError::Length { layout: LAYOUT_FULL, len: data.len() });
    }
    for b in data.chunks_exact(RECORD) {
        let signals = std::array::from_fn(|i| f64_at(b, 16 + 8 * i));
        let seq = u64::from_le_bytes(b[8..16].try_into().expect("8 bytes"));
        out.push(Sample::from_signals(f64_at(b, 0), seq, signals, u32_at(b, 72)));
    }
    Ok(())
}

fn decode_dense(first_seq: u64, data: &[u8], out: &mut Vec<Sample>) -> Result<(), BlockError> {
    let bad = || BlockError::Length { layout: LAYOUT_DENSE, len: data.len() };
    if data.len() < DENSE_HEADER {
        return Err(bad());
    }
    let (count, flags, exceptions) = (u32_at(data, 0), u32_at(data, 4), u32_at(data, 8));
    if u32_at(data, 12) != 0 {
        return Err(BlockError::Reserved(u32_at(data, 12)));
    }
    let body = DENSE_HEADER + count as usize * DENSE_RECORD;
    if data.len() != body + exceptions as usize * 8 {
        return Err(bad());
    }
    let start = out.len();
    for (i, b) in data[DENSE_HEADER..body].chunks_exact(DENSE_RECORD).enumerate() {
        let seq = first_seq + i as u64;
        out.push(Sample::from_signals(seq as f64 * TS, seq, std::array::from_fn(|k| f64_at(b, 8 * k)), flags));
    }
    // Exceptions name samples in increasing order, each once.
    let mut next = 0u32;
    for e in data[body..].chunks_exact(8) {
        let index = u32_at(e, 0);
        if index < next || index >= count {
            return Err(BlockError::Exception { index, count });
        }
        next = index + 1;
        out[start + index as usize].flags = u32_at(e, 4);
    }
    Ok(())
}

/// One sample's layout-1 record, with `flags` as given.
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

/// One sample's layout-2 record: its seven signals.
#[inline]
fn dense_record(s: &Sample) -> [u8; DENSE_RECORD] {
    let mut r = [0u8; DENSE_RECORD];
    for (d, x) in r.chunks_exact_mut(8).zip(s.signals()) {
        d.copy_from_slice(&x.to_le_bytes());
    }
    r
}

/// Encodes samples (at most [`BLOCK`]) as one block: layout 2 if their seqs run on from the
/// first and each `t` is its `seq * 0.002`, else layout 1. Returns the layout and the bytes.
pub fn encode(samples: &[Sample]) -> (i64, Vec<u8>) {
    let first = samples.first().map_or(0, |s| s.seq);
    let dense = samples.iter().enumerate().all(|(i, s)| {
        let seq = first.wrapping_add(i as u64);
        s.seq == seq && s.t.to_bits() == (seq as f64 * TS).to_bits()
    });
    if !dense || samples.len() > u32::MAX as usize {
        let mut v = Vec::with_capacity(samples.len() * RECORD);
        for s in samples {
            v.extend_from_slice(&record(s, s.flags));
        }
        return (LAYOUT_FULL, v);
    }
    // The block's flags: its most common value, so that the rest are the fewest exceptions
    // (a step's first samples saturated, an overrun now and then).
    let flags = most_common_flags(samples);
    let exceptions = samples.iter().filter(|s| s.flags != flags).count();
    let mut v = Vec::with_capacity(DENSE_HEADER + samples.len() * DENSE_RECORD + exceptions * 8);
    for x in [samples.len() as u32, flags, exceptions as u32, 0] {
        v.extend_from_slice(&x.to_le_bytes());
    }
    for s in samples {
        v.extend_from_slice(&dense_record(s));
    }
    for (i, s) in samples.iter().enumerate().filter(|(_, s)| s.flags != flags) {
        v.extend_from_slice(&(i as u32).to_le_bytes());
        v.extend_from_slice(&s.flags.to_le_bytes());
    }
    (LAYOUT_DENSE, v)
}

/// The flags value most samples have (the first such on a tie; 0 for none). Blocks hold a
/// handful of distinct values at most, so a short list beats a map.
fn most_common_flags(samples: &[Sample]) -> u32 {
    let mut seen: Vec<(u32, usize)> = Vec::new();
    for s in samples {
        match seen.iter_mut().find(|(f, _)| *f == s.flags) {
            Some((_, n)) => *n += 1,
            None => seen.push((s.flags, 1)),
        }
    }
    let mut best = (0, 0);
    for &(f, n) in &seen {
        if n > best.1 {
            best = (f, n);
        }
    }
    best.0
}

/// A batch of one record's consecutive samples made ready for the writer by its producer
/// (issue 30: encoding and hashing were half of the one writer's time on a batch job, and
/// the writer is the path every job waits on): the blocks, encoded, and, from a
/// producer that hashed every sample it sent from the record's first, the digest state
/// after this batch.
#[derive(Debug, Clone)]
pub struct Batch {
    /// The last sample's seq plus one (a realtime record may skip seqs within a batch).
    pub next_seq: u64,
    /// Blocks of up to [`BLOCK`] samples.
    pub blocks: Vec<Block>,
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
    /// before), its samples hashed and encoded whole: what producers sent before the
    /// recorder encoded block by block ([`Batch::of_blocks`]), kept as the tests' reference.
    #[cfg(test)]
    pub fn hashed(samples: &[Sample], running: &mut Digest, index: u64) -> Self {
        running.update(samples);
        let mut b = Self::encoded(samples);
        b.digest = Some(running.clone());
        b.index = index;
        b
    }

    /// A batch of blocks its producer encoded, `running` its digest after the last of
    /// them; `next_seq` is the last sample's seq plus one.
    pub fn of_blocks(blocks: Vec<Block>, next_seq: u64, running: &Digest, index: u64) -> Self {
        Self { next_seq, blocks, digest: Some(running.clone()), samples: Vec::new(), index }
    }

    /// The first sample's seq (0 for an empty batch).
    pub fn first_seq(&self) -> u64 {
        self.blocks.first().map_or(0, |b| b.first)
    }

    /// Samples in the batch.
    pub fn count(&self) -> usize {
        self.blocks.iter().map(|b| b.count).sum()
    }

    fn encoded(samples: &[Sample]) -> Self {
        Self {
            next_seq: samples.last().map_or(0, |s| s.seq + 1),
            blocks: samples.chunks(BLOCK).map(Block::of).collect(),
            digest: None,
            samples: Vec::new(),
            index: 0,
        }
    }
}

/// One encoded block, as a `sample_blocks` row stores it.
#[derive(Debug, Clone)]
pub struct Block {
    pub first: u64,
    pub count: usize,
    pub layout: i64,
    pub data: Vec<u8>,
}

impl Block {
    /// Encodes up to [`BLOCK`] consecutive samples (at least one).
    pub fn of(samples: &[Sample]) -> Self {
        let (layout, data) = encode(samples);
        Self { first: samples[0].seq, count: samples.len(), layout, data }
    }
}

/// Flags a digest leaves out: the host's timing (a tick that woke late), which no replay
/// can reproduce and which does not change the physics.
pub const DIGEST_MASK: u32 = !rt_core::sample::flags::OVERRUN;

/// A record's digest: SHA-256 over its samples as layout-1 records (whatever layout they are
/// stored in), in order, with the timing flag cleared; `sha256:` and 64 hex digits.
#[derive(Debug, Clone, Default)]
pub struct Digest(sha2::Sha256);

impl Digest {
    /// Hashes `samples` on. They go to SHA-256 a few dozen records at a time, not one by
    /// one: each call would first copy its 76 bytes into the hasher's 64-byte buffer
    /// (issue 30: that copying was a tenth of a batch job's simulation thread).
    pub fn update(&mut self, samples: &[Sample]) {
        use sha2::Digest as _;
        const AT_ONCE: usize = 64;
        let mut buf = [0u8; AT_ONCE * RECORD];
        for part in samples.chunks(AT_ONCE) {
            for (d, s) in buf.chunks_exact_mut(RECORD).zip(part) {
                d.copy_from_slice(&record(s, s.flags & DIGEST_MASK));
            }
            self.0.update(&buf[..part.len() * RECORD]);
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

    /// Samples whose every field is awkward: NaN, signed zero, a subnormal, infinities.
    fn odd(seqs: impl Iterator<Item = u64>) -> Vec<Sample> {
        seqs.map(|k| Sample {
            t: k as f64 * TS,
            seq: k,
            theta_t_ref: -0.0,
            theta_m_ref: f64::from_bits(0x7ff8_0000_dead_beef),
            theta_m: 1.0 / 3.0 + k as f64,
            theta_t: -1e-310,
            theta_t_est: f64::INFINITY,
            gamma_c: 2.5,
            voltage: -10.0,
            flags: 0,
        })
        .collect()
    }

    fn bits(x: &Sample) -> ([u64; 8], u64, u32) {
        let f = [x.t, x.theta_t_ref, x.theta_m_ref, x.theta_m, x.theta_t, x.theta_t_est, x.gamma_c, x.voltage];
        (f.map(f64::to_bits), x.seq, x.flags)
    }

    fn round_trip(s: &[Sample]) -> (i64, usize) {
        let (layout, b) = encode(s);
        let mut out = Vec::new();
        decode(s[0].seq as i64, s.len() as i64, layout, &b, &mut out).expect("decodes");
        assert_eq!(out.len(), s.len());
        for (a, b) in s.iter().zip(&out) {
            assert_eq!(bits(a), bits(b), "bit for bit, in layout {layout}");
        }
        (layout, b.len())
    }

    #[test]
    fn blocks_round_trip_bit_for_bit_in_both_layouts() {
        // Consecutive seqs on the 2 ms grid: layout 2, 56 bytes a sample plus the header.
        let mut s = odd(4000..5000);
        assert_eq!(round_trip(&s), (LAYOUT_DENSE, 16 + 1000 * 56));
        // Flags that change: the most common value is the block's, one exception per other
        // sample (a step's first samples saturated, an overrun at the end).
        s[0].flags = 0xdead_beef;
        s[1].flags = 0xdead_beef;
        s[999].flags = rt_core::sample::flags::OVERRUN;
        assert_eq!(round_trip(&s), (LAYOUT_DENSE, 16 + 1000 * 56 + 3 * 8));
        for x in &mut s[..600] {
            x.flags = 8;
        }
        assert_eq!(round_trip(&s), (LAYOUT_DENSE, 16 + 1000 * 56 + 400 * 8), "600 of 1000 carry 8");
        let mut s = odd(0..7);
        s[3].flags = 4;
        assert_eq!(round_trip(&s), (LAYOUT_DENSE, 16 + 7 * 56 + 8));
        // A skipped seq, or a t off the grid by one ulp: layout 1, every field kept.
        let gap = odd((0..3).chain(5..9));
        assert_eq!(round_trip(&gap), (LAYOUT_FULL, 7 * RECORD));
        let mut late = odd(10..20);
        late[4].t = f64::from_bits(late[4].t.to_bits() + 1);
        assert_eq!(round_trip(&late), (LAYOUT_FULL, 10 * RECORD));
        // One sample.
        assert_eq!(round_trip(&odd(7..8)).0, LAYOUT_DENSE);
    }

    #[test]
    fn a_block_that_is_not_whole_is_an_error_not_a_guess() {
        let (_, b) = encode(&odd(0..10));
        let mut out = Vec::new();
        let d = |b: &[u8], layout: i64, out: &mut Vec<Sample>| decode(0, 10, layout, b, out);
        assert_eq!(d(&b, 3, &mut out), Err(BlockError::Layout(3)));
        assert!(matches!(d(&b[..b.len() - 1], LAYOUT_DENSE, &mut out), Err(BlockError::Length { .. })));
        assert!(matches!(d(&b[..8], LAYOUT_DENSE, &mut out), Err(BlockError::Length { .. })));
        assert!(matches!(d(&b, LAYOUT_FULL, &mut out), Err(BlockError::Length { .. })));
        assert_eq!(decode(0, 11, LAYOUT_DENSE, &b, &mut out), Err(BlockError::Count { held: 10, row: 11 }));
        assert_eq!(decode(-1, 10, LAYOUT_DENSE, &b, &mut out), Err(BlockError::FirstSeq(-1)));
        let (l1, full) = encode(&odd((0..3).chain(5..8)));
        assert_eq!(l1, LAYOUT_FULL);
        assert_eq!(
            decode(1, 6, LAYOUT_FULL, &full, &mut out),
            Err(BlockError::FirstSeq(1)),
            "a row that lies about its first seq"
        );
        let mut r = b.clone();
        r[12] = 1;
        assert_eq!(d(&r, LAYOUT_DENSE, &mut out), Err(BlockError::Reserved(1)));
        // Exceptions past the block's end, out of order, or twice.
        let mut s = odd(0..10);
        s[3].flags = 1;
        s[9].flags = 1;
        let (_, b) = encode(&s);
        let (e1, e2) = (b.len() - 16, b.len() - 8);
        let with = |at: usize, index: u32| {
            let mut b = b.clone();
            b[at..at + 4].copy_from_slice(&index.to_le_bytes());
            b
        };
        assert_eq!(d(&with(e2, 10), LAYOUT_DENSE, &mut out), Err(BlockError::Exception { index: 10, count: 10 }));
        assert_eq!(d(&with(e2, 3), LAYOUT_DENSE, &mut out), Err(BlockError::Exception { index: 3, count: 10 }));
        assert_eq!(d(&with(e1, 9), LAYOUT_DENSE, &mut out), Err(BlockError::Exception { index: 9, count: 10 }));
        assert!(out.is_empty(), "nothing of a bad block is kept");
        // Beside a good block already read, a bad one leaves the good one whole.
        d(&b, LAYOUT_DENSE, &mut out).unwrap();
        assert!(d(&with(e2, 10), LAYOUT_DENSE, &mut out).is_err());
        assert_eq!(out.len(), 10);
    }

    #[test]
    fn the_digest_is_over_layout_1_whatever_the_stored_layout() {
        // The digest of the same samples read back from either layout is the same, and is
        // SHA-256 over their layout-1 records (what `rig-gateway verify` and replays use).
        // 150 samples: more than one of the digest's runs of 64 records, hashed whole and
        // in uneven pieces.
        let s = odd(0..150);
        let mut via_dense = Vec::new();
        let (l, b) = encode(&s);
        assert_eq!(l, LAYOUT_DENSE);
        decode(0, 150, l, &b, &mut via_dense).unwrap();
        let full: Vec<u8> = s.iter().flat_map(|x| record(x, x.flags)).collect();
        let mut via_full = Vec::new();
        decode(0, 150, LAYOUT_FULL, &full, &mut via_full).unwrap();
        let (mut a, mut c, mut pieces) = (Digest::default(), Digest::default(), Digest::default());
        a.update(&via_dense);
        c.update(&via_full);
        for part in [&s[..7], &s[7..71], &s[71..72], &s[72..]] {
            pieces.update(part);
        }
        use sha2::Digest as _;
        let want: String = sha2::Sha256::digest(&full).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(a.finish(), format!("sha256:{want}"));
        assert_eq!(c.finish(), format!("sha256:{want}"));
        assert_eq!(pieces.finish(), format!("sha256:{want}"));
    }
}
