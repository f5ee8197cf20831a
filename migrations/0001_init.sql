-- Experiments, their status history and their 500 Hz samples.
CREATE TABLE experiments (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    rig          TEXT    NOT NULL,
    owner        TEXT    NOT NULL,
    pacing       TEXT    NOT NULL,
    status       TEXT    NOT NULL,
    request      TEXT    NOT NULL,  -- JSON, every default filled in
    derived      TEXT    NOT NULL,  -- JSON: Kp, Kv, gamma
    stability    TEXT    NOT NULL,  -- JSON: Eq. (23) and closed-loop verdict
    metrics      TEXT,              -- JSON, when finished
    timing       TEXT,              -- JSON, when finished
    error        TEXT,
    ticks        INTEGER NOT NULL,  -- samples a complete record has
    sample_count INTEGER NOT NULL DEFAULT 0,
    version      TEXT    NOT NULL,
    created_at   TEXT    NOT NULL,
    started_at   TEXT,
    finished_at  TEXT
);
CREATE INDEX experiments_rig_status ON experiments (rig, status);
CREATE INDEX experiments_owner ON experiments (owner);
CREATE INDEX experiments_created ON experiments (created_at);

CREATE TABLE status_history (
    experiment_id INTEGER NOT NULL REFERENCES experiments (id),
    at            TEXT    NOT NULL,
    status        TEXT    NOT NULL,
    detail        TEXT
);
CREATE INDEX status_history_experiment ON status_history (experiment_id);

-- The 500 Hz samples, in blocks of consecutive samples (one row per block, committed as the
-- experiment runs). `data` is `count` records of 76 bytes, little-endian:
--   t f64, seq u64, theta_t_ref f64, theta_m_ref f64, theta_m f64, theta_t f64,
--   theta_t_est f64, gamma_c f64, voltage f64, flags u32
-- (bit-exact: NaN, the ground truth on a real rig, and signed zeros survive).
CREATE TABLE sample_blocks (
    experiment_id INTEGER NOT NULL,
    first_seq     INTEGER NOT NULL,
    count         INTEGER NOT NULL,
    data          BLOB    NOT NULL
);
CREATE UNIQUE INDEX sample_blocks_key ON sample_blocks (experiment_id, first_seq);
