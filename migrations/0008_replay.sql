-- Replay (issue 15): what a record needs to be run again and checked bit for bit. The
-- request (every default filled in, the seed among them) and the code version were kept
-- already; `model_version` is rt-core's MODEL_VERSION when the record was made, `digest`
-- the SHA-256 of its samples (the 76-byte layout of sample_blocks, in seq order, with the
-- flag that records the host's timing, OVERRUN = 2, cleared), written with its end.
ALTER TABLE experiments ADD COLUMN model_version TEXT;
ALTER TABLE experiments ADD COLUMN digest TEXT;
