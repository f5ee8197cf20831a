-- Sample blocks say which record layout they hold (1: the 76-byte layout of 0001), so a
-- later layout can be added without guessing; readers refuse a layout they do not know.
ALTER TABLE sample_blocks ADD COLUMN layout INTEGER NOT NULL DEFAULT 1;

-- One row that the health check rewrites to prove the database takes writes.
CREATE TABLE health_probe (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    at TEXT    NOT NULL
);
