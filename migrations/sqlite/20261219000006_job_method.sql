-- The method a job ran, kept beside its spec so that readers (comparisons) need not parse
-- the spec; filled from the stored specs of jobs made before.
ALTER TABLE jobs ADD COLUMN method TEXT NOT NULL DEFAULT 'hed-pf';
UPDATE jobs SET method = COALESCE(json_extract(spec, '$.method'), 'hed-pf');
