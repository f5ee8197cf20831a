//! Store-and-score: the one path from a producer of a run's samples (a batch worker, a rig's
//! drain thread) to the store and to the run's metrics.
//!
//! Both producers hand every recorded sample to a [`Recorder`], which batches them for the
//! writer and scores them as they pass (rt-core's one-pass `metrics::Accumulator`), so a
//! record's stored samples and its metrics are always made from the same sequence.

use rt_core::metrics::{Accumulator, Metrics};
use rt_core::sample::Sample;

use super::blocks::{Batch, Block, Digest, BLOCK};
use super::db::SampleSink;
use super::error::StoreResult;
use crate::domain::ExperimentId;

/// The samples of one run on their way to the store, and its metrics so far.
///
/// Samples are encoded and hashed a block at a time as they come (issue 30): the block being
/// filled (at most [`BLOCK`] samples, 80 kB) stays in the CPU's L2, where a whole batch of
/// samples kept until it was sent (240 kB for a batch worker's 3 000) was written, then read
/// back twice (the digest, the encoding). A batch still goes to the writer as the blocks `chunks(BLOCK)` of its
/// samples would make, and the digest is over the same samples in the same order.
#[derive(Debug)]
pub struct Recorder {
    id: ExperimentId,
    sink: SampleSink,
    batch: usize,
    /// The block being filled.
    buf: Vec<Sample>,
    /// The batch's blocks so far, encoded, and how many samples they hold.
    blocks: Vec<Block>,
    in_blocks: usize,
    /// The last sample's seq plus one.
    next_seq: u64,
    acc: Accumulator,
    count: u64,
    /// The digest of every sample encoded so far: each block is encoded and hashed here, on
    /// the producer's thread, not in the one writer.
    digest: Digest,
    /// Batches sent.
    sent: u64,
}

/// What a recorder ends with.
#[derive(Debug)]
pub struct Recorded {
    /// Samples handed to the store.
    pub count: u64,
    pub metrics: Metrics,
    /// The last batch could not be queued (the writer is gone).
    pub error: Option<super::StoreError>,
}

impl Recorder {
    /// Records experiment `id` through `sink` in batches of `batch` samples, scoring
    /// against the trajectory's end `target`.
    pub fn new(id: ExperimentId, sink: SampleSink, target: f64, batch: usize) -> Self {
        let batch = batch.max(1);
        Self {
            id,
            sink,
            batch,
            buf: Vec::with_capacity(batch.min(BLOCK)),
            blocks: Vec::with_capacity(batch.div_ceil(BLOCK)),
            in_blocks: 0,
            next_seq: 0,
            acc: Accumulator::new(target),
            count: 0,
            digest: Default::default(),
            sent: 0,
        }
    }

    pub fn id(&self) -> ExperimentId {
        self.id
    }

    /// Samples taken so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Scores from here on against `target` instead (a real rig starts wherever its joint
    /// is: its metrics are taken against where the joint goes). Only before the first sample.
    pub fn rescore(&mut self, target: f64) {
        self.acc = Accumulator::new(target);
    }

    /// Takes one sample; a full batch goes to the store (waiting while the writer is behind).
    pub fn push(&mut self, s: &Sample) -> StoreResult<()> {
        self.buf.push(*s);
        self.acc.push(s);
        self.count += 1;
        self.next_seq = s.seq + 1;
        if self.buf.len() >= BLOCK || self.in_blocks + self.buf.len() >= self.batch {
            self.seal();
        }
        if self.in_blocks >= self.batch {
            self.send()?;
        }
        Ok(())
    }

    /// Encodes and hashes the block being filled.
    fn seal(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        self.digest.update(&self.buf);
        self.blocks.push(Block::of(&self.buf));
        self.in_blocks += self.buf.len();
        self.buf.clear();
    }

    fn send(&mut self) -> StoreResult<()> {
        self.seal();
        let blocks = std::mem::replace(&mut self.blocks, Vec::with_capacity(self.batch.div_ceil(BLOCK)));
        let b = Batch::of_blocks(blocks, self.next_seq, &self.digest, self.sent);
        self.sent += 1;
        self.in_blocks = 0;
        self.sink.blocking_send_batch(self.id, b)
    }

    /// Sends what is left and returns the count and the metrics.
    pub fn finish(mut self) -> Recorded {
        let error = match self.buf.is_empty() && self.blocks.is_empty() {
            true => None,
            false => self.send().err(),
        };
        Recorded { count: self.count, metrics: self.acc.finish(), error }
    }
}
