-- Classes (issue 29): courses with their members, rigs and booking policy; assignments graded
-- from a run's stored metrics; LTI 1.3 platforms the gateway is a tool of; the identities
-- users sign in with elsewhere (an LMS, the university's OpenID provider).

-- Who a user is at another party: (issuer, subject) is stable there, the user's name here
-- may be anything. One user may have several (an LMS and the university's provider).
CREATE TABLE identities (
    issuer     TEXT    NOT NULL,
    subject    TEXT    NOT NULL,
    user_id    INTEGER NOT NULL REFERENCES users (id) ON DELETE CASCADE,
    email      TEXT,
    created_at TEXT    NOT NULL,
    PRIMARY KEY (issuer, subject)
);
CREATE INDEX identities_user ON identities (user_id);

-- An LMS registered by an admin: what it told us (issuer, client id, deployments, its
-- endpoints and keys).
CREATE TABLE lti_platforms (
    id             INTEGER PRIMARY KEY AUTOINCREMENT,
    name           TEXT    NOT NULL,
    issuer         TEXT    NOT NULL,
    client_id      TEXT    NOT NULL,
    deployments    TEXT    NOT NULL,  -- JSON array of deployment ids
    auth_login_url TEXT    NOT NULL,
    auth_token_url TEXT    NOT NULL,
    jwks_url       TEXT    NOT NULL,
    created_at     TEXT    NOT NULL,
    UNIQUE (issuer, client_id)
);

-- The tool's own signing keys (RSA, PKCS#1 DER); the newest signs, all are published.
CREATE TABLE tool_keys (
    kid        TEXT PRIMARY KEY,
    der        BLOB NOT NULL,
    created_at TEXT NOT NULL
);

-- id_token nonces seen, until their token would have expired (a replayed launch is refused).
CREATE TABLE seen_nonces (
    nonce      TEXT    PRIMARY KEY,
    expires_ms INTEGER NOT NULL
);

CREATE TABLE courses (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    title        TEXT    NOT NULL,
    -- JSON array of rig ids its students may use; NULL: every rig.
    rigs         TEXT,
    -- JSON object of booking-policy keys that override the gateway's [bookings] for its
    -- students (min_slot_s, max_slot_s, horizon_days, max_upcoming, max_per_week).
    policy       TEXT    NOT NULL DEFAULT '{}',
    -- Made by an LTI launch: the platform and its context (the LMS course).
    lti_platform INTEGER REFERENCES lti_platforms (id),
    lti_context  TEXT,
    -- The Names and Role service of the context, and its line-items (AGS) URL.
    nrps_url     TEXT,
    lineitems_url TEXT,
    created_at   TEXT    NOT NULL,
    UNIQUE (lti_platform, lti_context)
);

CREATE TABLE course_members (
    course_id INTEGER NOT NULL REFERENCES courses (id) ON DELETE CASCADE,
    user_id   INTEGER NOT NULL REFERENCES users (id) ON DELETE CASCADE,
    role      TEXT    NOT NULL CHECK (role IN ('student', 'instructor')),
    -- 'lti' when the LMS roster put them here (a roster sync may take them out again).
    source    TEXT    NOT NULL DEFAULT 'manual',
    added_at  TEXT    NOT NULL,
    PRIMARY KEY (course_id, user_id)
);
CREATE INDEX course_members_user ON course_members (user_id);

CREATE TABLE assignments (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    course_id   INTEGER NOT NULL REFERENCES courses (id) ON DELETE CASCADE,
    title       TEXT    NOT NULL,
    instructions TEXT   NOT NULL DEFAULT '',
    -- JSON object: the fields of an experiment request the assignment fixes.
    task        TEXT    NOT NULL,
    -- JSON array: the only request fields a student sets (the rest are the task's or the
    -- defaults), e.g. ["gains", "seed"].
    student_fields TEXT NOT NULL DEFAULT '["gains","seed"]',
    -- JSON array of criteria on the stored metrics, each with its points.
    criteria    TEXT    NOT NULL,
    due_at      TEXT,
    -- The LMS gradebook column (AGS line item URL), once the platform told us.
    lineitem    TEXT,
    created_at  TEXT    NOT NULL
);

-- A run made for an assignment, and its score once it ended.
CREATE TABLE assignment_runs (
    experiment_id INTEGER PRIMARY KEY,
    assignment_id INTEGER NOT NULL REFERENCES assignments (id) ON DELETE CASCADE,
    user_id       INTEGER NOT NULL REFERENCES users (id) ON DELETE CASCADE,
    score         REAL,
    max_score     REAL,
    detail        TEXT,     -- JSON: each criterion, the value measured, met or not
    scored_at     TEXT,
    -- Grade passback: when the LMS took the score, or why it did not.
    posted_at     TEXT,
    post_error    TEXT,
    created_at    TEXT    NOT NULL
);
CREATE INDEX assignment_runs_assignment ON assignment_runs (assignment_id, user_id);

-- A booking made under a course follows the course's policy and counts against its quotas.
ALTER TABLE bookings ADD COLUMN course_id INTEGER;
