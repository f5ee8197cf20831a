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

CREATE TABLE samples (
    experiment_id INTEGER NOT NULL,
    seq           INTEGER NOT NULL,
    t             REAL    NOT NULL,
    theta_t_ref   REAL,
    theta_m_ref   REAL,
    theta_m       REAL,
    theta_t       REAL,
    theta_t_est   REAL,
    gamma_c       REAL,
    voltage       REAL,
    flags         INTEGER NOT NULL,
    PRIMARY KEY (experiment_id, seq)
) WITHOUT ROWID;
