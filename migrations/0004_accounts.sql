-- Accounts (issue 10): users with a role, API tokens and browser sessions (both stored as
-- SHA-256 hashes of high-entropy secrets; passwords as Argon2id PHC strings), and the audit
-- log of every state change.
CREATE TABLE users (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    name          TEXT    NOT NULL UNIQUE,
    role          TEXT    NOT NULL CHECK (role IN ('student', 'instructor', 'admin')),
    password_hash TEXT,
    disabled      INTEGER NOT NULL DEFAULT 0,
    created_at    TEXT    NOT NULL
);

CREATE TABLE tokens (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    prefix     TEXT    NOT NULL UNIQUE,  -- shown in lists and used to revoke; not secret
    hash       BLOB    NOT NULL,         -- SHA-256 of the whole token
    user_id    INTEGER NOT NULL REFERENCES users (id),
    scopes     TEXT    NOT NULL,         -- comma-separated
    created_at TEXT    NOT NULL,
    expires_at TEXT,
    revoked_at TEXT
);

-- Browser sessions and one-time login links: SHA-256 of the cookie / code.
CREATE TABLE sessions (
    hash       BLOB    PRIMARY KEY,
    user_id    INTEGER NOT NULL REFERENCES users (id),
    kind       TEXT    NOT NULL CHECK (kind IN ('session', 'once')),
    created_at TEXT    NOT NULL,
    expires_at TEXT    NOT NULL
);

CREATE TABLE audit_log (
    id     INTEGER PRIMARY KEY AUTOINCREMENT,
    at     TEXT    NOT NULL,
    actor  TEXT    NOT NULL,
    action TEXT    NOT NULL,
    target TEXT,
    origin TEXT,
    detail TEXT
);
CREATE INDEX audit_log_at ON audit_log (at);
