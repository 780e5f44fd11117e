-- The PostgreSQL schema: the same tables, columns and rules as the SQLite migrations in
-- ../sqlite/ reach after their last one, made in one step (PostgreSQL had no databases of
-- ours before it). Times in *_ms columns are Unix milliseconds; the others are RFC 3339
-- text for people, as on SQLite, so that rows read back the same on both backends.

-- Recordings (uploaded image sequences) and the index of their frames; the frame bytes
-- live as files, this table is their index.
CREATE TABLE recordings (
    id              TEXT PRIMARY KEY,
    name            TEXT NOT NULL,
    fps             DOUBLE PRECISION NOT NULL CHECK (fps > 0),
    pixel_size_mm   DOUBLE PRECISION CHECK (pixel_size_mm IS NULL OR pixel_size_mm > 0),
    notes           TEXT,
    state           TEXT NOT NULL DEFAULT 'open' CHECK (state IN ('open', 'sealed')),
    width           BIGINT CHECK (width IS NULL OR width > 0),
    height          BIGINT CHECK (height IS NULL OR height > 0),
    channels        BIGINT CHECK (channels IS NULL OR channels IN (1, 3)),
    frame_count     BIGINT NOT NULL DEFAULT 0 CHECK (frame_count >= 0),
    bytes           BIGINT NOT NULL DEFAULT 0 CHECK (bytes >= 0),
    created_at      TEXT NOT NULL,
    sealed_at       TEXT,
    -- What the ingest noticed about the source: a JSON array of {code, message}.
    warnings        TEXT NOT NULL DEFAULT '[]' CHECK (warnings::jsonb IS NOT NULL),
    -- A retried create with the same Idempotency-Key returns the first recording.
    idempotency_key TEXT UNIQUE
);

CREATE INDEX recordings_by_creation ON recordings (created_at DESC, id DESC);

CREATE TABLE frames (
    recording_id TEXT NOT NULL REFERENCES recordings (id) ON DELETE CASCADE,
    idx          BIGINT NOT NULL CHECK (idx >= 0),
    sha256       TEXT NOT NULL CHECK (length(sha256) = 64),
    size         BIGINT NOT NULL CHECK (size > 0),
    width        BIGINT NOT NULL CHECK (width > 0),
    height       BIGINT NOT NULL CHECK (height > 0),
    bit_depth    BIGINT NOT NULL CHECK (bit_depth IN (8, 10, 12, 16)),
    channels     BIGINT NOT NULL CHECK (channels IN (1, 3)),
    format       TEXT NOT NULL CHECK (format IN ('png', 'tiff', 'bmp', 'jpeg')),
    file         TEXT NOT NULL,
    PRIMARY KEY (recording_id, idx)
);

-- Jobs: a durable queue. A job is queued, then claimed by one worker under a lease
-- (worker_id, lease_until_ms, heartbeat_ms), and ends succeeded, failed or cancelled.
CREATE TABLE jobs (
    id               TEXT PRIMARY KEY,
    recording_id     TEXT NOT NULL REFERENCES recordings (id) ON DELETE CASCADE,
    -- The JobSpec as accepted, defaults filled in: kept as the text it was accepted as
    -- (an idempotent retry compares it byte for byte), and checked to be JSON.
    spec             TEXT NOT NULL CHECK (spec::jsonb IS NOT NULL),
    method           TEXT NOT NULL DEFAULT 'hed-pf',
    idempotency_key  TEXT UNIQUE,
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempts         BIGINT NOT NULL DEFAULT 0 CHECK (attempts >= 0),
    max_attempts     BIGINT NOT NULL CHECK (max_attempts >= 1),
    -- A queued job is not claimed before this (retry backoff).
    not_before_ms    BIGINT NOT NULL DEFAULT 0,
    worker_id        TEXT,
    lease_until_ms   BIGINT,
    heartbeat_ms     BIGINT,
    cancel_requested BOOLEAN NOT NULL DEFAULT FALSE,
    progress_stage   TEXT NOT NULL DEFAULT 'queued',
    progress_done    BIGINT NOT NULL DEFAULT 0 CHECK (progress_done >= 0),
    progress_total   BIGINT NOT NULL DEFAULT 0 CHECK (progress_total >= 0),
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
CREATE INDEX jobs_claimable ON jobs (created_at, id) WHERE state = 'queued';
CREATE INDEX jobs_by_recording ON jobs (recording_id);

-- Every change of a job's row, announced to the processes that LISTEN on `hedpf_jobs`
-- (workers wake for a queued job, event streams for progress) when its transaction
-- commits: the payload is the new state, a space and the job's id.
CREATE FUNCTION jobs_notify() RETURNS trigger AS $$
BEGIN
    PERFORM pg_notify('hedpf_jobs', NEW.state || ' ' || NEW.id);
    RETURN NULL;
END;
$$ LANGUAGE plpgsql;

CREATE TRIGGER jobs_notify
AFTER INSERT OR UPDATE ON jobs
FOR EACH ROW EXECUTE FUNCTION jobs_notify();

-- A job's results, written in the same transaction as its move to succeeded; the modal
-- documents beside the displacements.
CREATE TABLE job_results (
    job_id        TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    -- The displacements document, served byte for byte (so TEXT, not JSONB).
    displacements TEXT NOT NULL CHECK (displacements::jsonb IS NOT NULL),
    spectra       TEXT CHECK (spectra IS NULL OR spectra::jsonb IS NOT NULL),
    frequencies   TEXT CHECK (frequencies IS NULL OR frequencies::jsonb IS NOT NULL),
    report        TEXT CHECK (report IS NULL OR report::jsonb IS NOT NULL)
);

-- Only a succeeded job has results.
CREATE FUNCTION job_results_only_for_succeeded() RETURNS trigger AS $$
BEGIN
    IF (SELECT state FROM jobs WHERE id = NEW.job_id) IS DISTINCT FROM 'succeeded' THEN
        RAISE EXCEPTION 'results belong to a succeeded job';
    END IF;
    RETURN NEW;
END;
$$ LANGUAGE plpgsql;

CREATE TRIGGER job_results_only_for_succeeded
BEFORE INSERT ON job_results
FOR EACH ROW EXECUTE FUNCTION job_results_only_for_succeeded();

-- Preview strips of magnified crops (PNG), one per band and ROI of a job, written with
-- its results; `seq` keeps the order they were written in (ROI order within a band).
CREATE TABLE job_previews (
    job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    band   BIGINT NOT NULL CHECK (band >= 0),
    roi    TEXT NOT NULL,
    frames TEXT NOT NULL CHECK (frames::jsonb IS NOT NULL),
    png    BYTEA NOT NULL,
    seq    BIGINT GENERATED ALWAYS AS IDENTITY,
    PRIMARY KEY (job_id, band, roi)
);
