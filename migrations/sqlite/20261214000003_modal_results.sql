-- The modal stage's documents beside the displacements: spectra, resonances and the
-- report, written in the same transaction as the job's success. Jobs that succeeded
-- before this migration have NULL here; the service computes them from the stored
-- displacements and spec when first asked, and keeps them.
ALTER TABLE job_results ADD COLUMN spectra TEXT CHECK (spectra IS NULL OR json_valid(spectra));
ALTER TABLE job_results ADD COLUMN frequencies TEXT
    CHECK (frequencies IS NULL OR json_valid(frequencies));
ALTER TABLE job_results ADD COLUMN report TEXT CHECK (report IS NULL OR json_valid(report));
