-- A retried POST /v1/recordings with the same Idempotency-Key returns the first recording,
-- so that a client resuming an interrupted upload finds the recording it made.
ALTER TABLE recordings ADD COLUMN idempotency_key TEXT;
CREATE UNIQUE INDEX recordings_idempotency_key ON recordings (idempotency_key);
