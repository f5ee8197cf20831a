-- Retention: when the samples of a finished experiment were removed by the retention policy
-- (`storage.retention_days`, `rig-gateway prune`). The record, its metrics and its
-- sample_count stay; only the sample_blocks rows go.
ALTER TABLE experiments ADD COLUMN samples_pruned_at TEXT;
CREATE INDEX experiments_finished ON experiments (finished_at);
