-- Identified models (issue 15): a modal model of the arm fitted to the FRF of a stored
-- experiment (POST /api/v1/analysis/identify). `model` is its JSON (modes, feed-through,
-- the fit's error and band, the payload the record was made with); the experiment it came
-- from may be deleted later, the model stays.
CREATE TABLE models (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    experiment_id INTEGER NOT NULL,
    owner         TEXT    NOT NULL,
    created_at    TEXT    NOT NULL,
    model         TEXT    NOT NULL
);
CREATE INDEX models_owner ON models (owner);
