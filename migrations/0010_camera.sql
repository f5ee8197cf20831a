-- Camera (issue 28): the frames of a realtime run's time span, kept with its record. `t` is
-- seconds from the run's first sample (its t = 0), on the loop's clock, so that a frame and
-- the samples of the same instant line up; `format` is the image's ("jpeg"). Removed with
-- the record and pruned with its samples (retention).
CREATE TABLE camera_frames (
    experiment_id INTEGER NOT NULL REFERENCES experiments(id),
    seq INTEGER NOT NULL,
    t REAL NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    format TEXT NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (experiment_id, seq)
);
