-- Labs as tenants, as the SQLite migration 20261222000008_labs.sql: every recording and
-- job belongs to a lab; API keys kept as their sha256; the audit log.
ALTER TABLE recordings ADD COLUMN lab TEXT NOT NULL DEFAULT 'default';
ALTER TABLE jobs ADD COLUMN lab TEXT NOT NULL DEFAULT 'default';
CREATE INDEX recordings_by_lab ON recordings (lab, created_at DESC, id DESC);
CREATE INDEX jobs_by_lab ON jobs (lab, state);

CREATE TABLE api_keys (
    id         TEXT PRIMARY KEY,
    lab        TEXT NOT NULL CHECK (length(lab) > 0),
    admin      BOOLEAN NOT NULL DEFAULT FALSE,
    sha256     TEXT NOT NULL UNIQUE CHECK (length(sha256) = 64),
    created_at TEXT NOT NULL,
    revoked_at TEXT
);

CREATE TABLE audit_log (
    seq    BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    at     TEXT NOT NULL,
    key_id TEXT,
    lab    TEXT NOT NULL,
    action TEXT NOT NULL,
    target TEXT NOT NULL
);
