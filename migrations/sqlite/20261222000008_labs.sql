-- Labs as tenants: every recording and job belongs to a lab (the creating key's); rows
-- made before labs existed belong to the default lab. API keys are kept as the sha256 of
-- the key (never the key), each of one lab, some of them admin keys that see every lab.
-- The audit log records who created, sealed, deleted and cancelled what, and when.
ALTER TABLE recordings ADD COLUMN lab TEXT NOT NULL DEFAULT 'default';
ALTER TABLE jobs ADD COLUMN lab TEXT NOT NULL DEFAULT 'default';
CREATE INDEX recordings_by_lab ON recordings (lab, created_at DESC, id DESC);
CREATE INDEX jobs_by_lab ON jobs (lab, state);

CREATE TABLE api_keys (
    id         TEXT PRIMARY KEY,
    lab        TEXT NOT NULL CHECK (length(lab) > 0),
    admin      INTEGER NOT NULL DEFAULT 0 CHECK (admin IN (0, 1)),
    -- hex sha256 of the whole key; the key itself is shown once, at creation.
    sha256     TEXT NOT NULL UNIQUE CHECK (length(sha256) = 64),
    created_at TEXT NOT NULL,
    revoked_at TEXT
);

CREATE TABLE audit_log (
    seq    INTEGER PRIMARY KEY AUTOINCREMENT,
    at     TEXT NOT NULL,
    -- The key that acted (an api_keys id, `config` for a key from the configuration,
    -- none without authentication or from the command line).
    key_id TEXT,
    lab    TEXT NOT NULL,
    action TEXT NOT NULL,
    target TEXT NOT NULL
);
