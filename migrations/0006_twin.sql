-- The digital twin (issue 12): every run on a real rig is also simulated with the same
-- request (gains, trajectory, payload, plant, seed), open loop, from where the real joint
-- started. The prediction is stored beside the measurement, in the layout of sample_blocks
-- (one row per block of consecutive samples, `seq` aligned with the measured record), and
-- `experiments.twin` holds its summary (JSON: mode, offset, predicted metrics, the twin's
-- error against the measurement). Both are written in the transaction that closes the record.
CREATE TABLE twin_blocks (
    experiment_id INTEGER NOT NULL,
    first_seq     INTEGER NOT NULL,
    count         INTEGER NOT NULL,
    data          BLOB    NOT NULL,
    layout        INTEGER NOT NULL DEFAULT 1
);
CREATE UNIQUE INDEX twin_blocks_key ON twin_blocks (experiment_id, first_seq);
ALTER TABLE experiments ADD COLUMN twin TEXT;
ALTER TABLE experiments ADD COLUMN twin_count INTEGER NOT NULL DEFAULT 0;
