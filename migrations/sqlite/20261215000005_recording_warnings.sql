-- What the ingest noticed about a recording's source that a user should know (a lossy
-- video codec, for one): a JSON array of {code, message}, never a reason to refuse.
ALTER TABLE recordings ADD COLUMN warnings TEXT NOT NULL DEFAULT '[]' CHECK (json_valid(warnings));
