-- Jobs: a durable queue. A job is queued, then claimed by one worker under a lease
-- (worker_id, lease_until, heartbeat_at), and ends succeeded, failed or cancelled.
-- Times in *_ms columns are Unix milliseconds; the others are RFC 3339 text for people.
CREATE TABLE jobs (
    id               TEXT PRIMARY KEY NOT NULL,
    recording_id     TEXT NOT NULL REFERENCES recordings (id) ON DELETE CASCADE,
    -- The JobSpec as accepted, defaults filled in (JSON).
    spec             TEXT NOT NULL CHECK (json_valid(spec)),
    idempotency_key  TEXT UNIQUE,
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0 CHECK (attempts >= 0),
    max_attempts     INTEGER NOT NULL CHECK (max_attempts >= 1),
    -- A queued job is not claimed before this (retry backoff).
    not_before_ms    INTEGER NOT NULL DEFAULT 0,
    worker_id        TEXT,
    lease_until_ms   INTEGER,
    heartbeat_ms     INTEGER,
    cancel_requested INTEGER NOT NULL DEFAULT 0 CHECK (cancel_requested IN (0, 1)),
    progress_stage   TEXT NOT NULL DEFAULT 'queued',
    progress_done    INTEGER NOT NULL DEFAULT 0 CHECK (progress_done >= 0),
    progress_total   INTEGER NOT NULL DEFAULT 0 CHECK (progress_total >= 0),
    error_code       TEXT,
    error_detail     TEXT,
    created_at       TEXT NOT NULL,
    started_at       TEXT,
    finished_at      TEXT,
    -- Exactly the running jobs hold a lease.
    CHECK ((state = 'running') = (worker_id IS NOT NULL AND lease_until_ms IS NOT NULL)),
    -- Finished jobs have a finish time; failed ones say why (a queued job may keep the
    -- error of the attempt that will be retried).
    CHECK ((state IN ('succeeded', 'failed', 'cancelled')) = (finished_at IS NOT NULL)),
    CHECK (state <> 'failed' OR error_code IS NOT NULL)
);

CREATE INDEX jobs_by_creation ON jobs (created_at DESC, id DESC);
CREATE INDEX jobs_claimable ON jobs (state, not_before_ms, created_at);
CREATE INDEX jobs_by_recording ON jobs (recording_id);

-- A job's results, written in the same transaction as its move to succeeded.
CREATE TABLE job_results (
    job_id        TEXT PRIMARY KEY NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    -- The displacements document, served byte for byte.
    displacements TEXT NOT NULL CHECK (json_valid(displacements))
) WITHOUT ROWID;

-- Only a succeeded job has results.
CREATE TRIGGER job_results_only_for_succeeded
BEFORE INSERT ON job_results
WHEN (SELECT state FROM jobs WHERE id = NEW.job_id) IS NOT 'succeeded'
BEGIN
    SELECT RAISE(ABORT, 'results belong to a succeeded job');
END;
