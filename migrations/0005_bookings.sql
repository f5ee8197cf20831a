-- Bookings and the rig lease (issue 10).
--
-- A booking is a slot on a rig held by one user, or a maintenance block an instructor puts on
-- it. Times are Unix milliseconds (UTC). Two live bookings of one rig never overlap: the
-- triggers below refuse it inside the inserting transaction, so it holds however many
-- requests race (the code's own checks only make the error message friendlier).
CREATE TABLE bookings (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    rig          TEXT    NOT NULL,
    holder       TEXT    NOT NULL,
    kind         TEXT    NOT NULL CHECK (kind IN ('slot', 'maintenance')),
    start_ms     INTEGER NOT NULL,
    end_ms       INTEGER NOT NULL,
    note         TEXT,
    created_by   TEXT    NOT NULL,
    created_at   TEXT    NOT NULL,
    cancelled_at TEXT,
    CHECK (end_ms > start_ms)
);
CREATE INDEX bookings_rig_time ON bookings (rig, start_ms);
CREATE INDEX bookings_holder_time ON bookings (holder, start_ms);

CREATE TRIGGER bookings_no_overlap_insert BEFORE INSERT ON bookings
WHEN NEW.cancelled_at IS NULL AND EXISTS (
    SELECT 1 FROM bookings b
    WHERE b.rig = NEW.rig AND b.cancelled_at IS NULL AND b.start_ms < NEW.end_ms AND NEW.start_ms < b.end_ms)
BEGIN
    SELECT RAISE(ABORT, 'booking overlaps another booking of this rig');
END;

CREATE TRIGGER bookings_no_overlap_update BEFORE UPDATE OF start_ms, end_ms, cancelled_at ON bookings
WHEN NEW.cancelled_at IS NULL AND EXISTS (
    SELECT 1 FROM bookings b
    WHERE b.rig = NEW.rig AND b.id <> NEW.id AND b.cancelled_at IS NULL
      AND b.start_ms < NEW.end_ms AND NEW.start_ms < b.end_ms)
BEGIN
    SELECT RAISE(ABORT, 'booking overlaps another booking of this rig');
END;

-- Each rig's lease epoch: it grows every time the lease changes hands and at every start, so
-- a command stamped with an older one is known to be stale.
CREATE TABLE leases (
    rig   TEXT    PRIMARY KEY,
    epoch INTEGER NOT NULL
);

-- Experiments their owner shared with other users (read-only access).
CREATE TABLE experiment_shares (
    experiment_id INTEGER NOT NULL,
    user          TEXT    NOT NULL,
    created_at    TEXT    NOT NULL,
    PRIMARY KEY (experiment_id, user)
);
CREATE INDEX experiment_shares_user ON experiment_shares (user);
CREATE TRIGGER experiment_shares_follow_delete AFTER DELETE ON experiments
BEGIN
    DELETE FROM experiment_shares WHERE experiment_id = OLD.id;
END;

-- Per-user submission quotas count the last hour's submissions of an owner.
CREATE INDEX experiments_owner_created ON experiments (owner, created_at);

-- A user's calendar feed key (SHA-256), for calendar apps that cannot send a header.
ALTER TABLE users ADD COLUMN calendar_key BLOB;
