-- An account's life after it is added (issue 32): an e-mail from a class roster, and whether
-- its holder must choose a password (a reset or a roster's one-time link: the session such a
-- link opens may set one without the old).
ALTER TABLE users ADD COLUMN email TEXT;
ALTER TABLE users ADD COLUMN must_set_password INTEGER NOT NULL DEFAULT 0;
