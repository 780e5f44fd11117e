-- Recordings (uploaded image sequences) and the index of their frames.
-- Frame bytes live as files under the data dir; this table is their index.
CREATE TABLE recordings (
    id            TEXT PRIMARY KEY NOT NULL,
    name          TEXT NOT NULL,
    fps           REAL NOT NULL CHECK (fps > 0),
    pixel_size_mm REAL CHECK (pixel_size_mm IS NULL OR pixel_size_mm > 0),
    notes         TEXT,
    state         TEXT NOT NULL DEFAULT 'open' CHECK (state IN ('open', 'sealed')),
    width         INTEGER CHECK (width IS NULL OR width > 0),
    height        INTEGER CHECK (height IS NULL OR height > 0),
    channels      INTEGER CHECK (channels IS NULL OR channels IN (1, 3)),
    frame_count   INTEGER NOT NULL DEFAULT 0 CHECK (frame_count >= 0),
    bytes         INTEGER NOT NULL DEFAULT 0 CHECK (bytes >= 0),
    created_at    TEXT NOT NULL,
    sealed_at     TEXT
);

CREATE INDEX recordings_by_creation ON recordings (created_at DESC, id DESC);

CREATE TABLE frames (
    recording_id TEXT NOT NULL REFERENCES recordings (id) ON DELETE CASCADE,
    idx          INTEGER NOT NULL CHECK (idx >= 0),
    sha256       TEXT NOT NULL CHECK (length(sha256) = 64),
    size         INTEGER NOT NULL CHECK (size > 0),
    width        INTEGER NOT NULL CHECK (width > 0),
    height       INTEGER NOT NULL CHECK (height > 0),
    bit_depth    INTEGER NOT NULL CHECK (bit_depth IN (8, 10, 12, 16)),
    channels     INTEGER NOT NULL CHECK (channels IN (1, 3)),
    format       TEXT NOT NULL CHECK (format IN ('png', 'tiff', 'bmp', 'jpeg')),
    file         TEXT NOT NULL,
    PRIMARY KEY (recording_id, idx)
) WITHOUT ROWID;
