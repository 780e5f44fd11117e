-- Preview strips of magnified crops (PNG), one per band and ROI of a job, written with
-- its results in the success transaction; served by GET /v1/jobs/{id}/magnified.
CREATE TABLE job_previews (
    job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    band INTEGER NOT NULL CHECK (band >= 0),
    roi TEXT NOT NULL,
    frames TEXT NOT NULL CHECK (json_valid(frames)),
    png BLOB NOT NULL,
    PRIMARY KEY (job_id, band, roi)
);
