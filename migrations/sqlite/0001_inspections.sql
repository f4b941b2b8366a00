-- Calibrations an inspection was measured with, stored once, by content hash.
CREATE TABLE calibrations (
    hash        TEXT PRIMARY KEY,      -- sha256 of sensor_toml || 0x00 || urdf
    sensor_toml TEXT NOT NULL,
    urdf        TEXT NOT NULL,
    created_at  TEXT NOT NULL          -- RFC 3339, UTC
);

-- Every attempt a cell controller made: measured (pass / fail) or not (error).
CREATE TABLE inspections (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    cell             TEXT NOT NULL,
    request_id       TEXT NOT NULL,
    content_hash     TEXT NOT NULL,    -- sha256 of both images and the meta JSON
    created_at       TEXT NOT NULL,    -- RFC 3339, UTC, millisecond precision
    feature          TEXT NOT NULL,
    part_serial      TEXT,
    verdict          TEXT NOT NULL CHECK (verdict IN ('pass', 'fail', 'error')),
    http_status      INTEGER NOT NULL,
    response_json    TEXT NOT NULL,    -- the body answered, returned again on a retry
    meta_json        TEXT NOT NULL,    -- the request's meta part, as it came
    calibration_hash TEXT NOT NULL REFERENCES calibrations (hash),
    tolerances_json  TEXT,
    method           TEXT NOT NULL,
    software_version TEXT NOT NULL,
    laser_sha256     TEXT NOT NULL,
    led_sha256       TEXT NOT NULL,
    -- Results, for filtering, statistics and CSV (NULL when not measured).
    center_x_base_mm REAL,
    center_y_base_mm REAL,
    center_z_base_mm REAL,
    diameter_mm      REAL,
    dev_x_mm         REAL,
    dev_y_mm         REAL,
    dev_normal_mm    REAL,
    true_position_mm REAL,
    diameter_dev_mm  REAL,
    normal_dev_deg   REAL,
    UNIQUE (cell, request_id)
);

CREATE INDEX inspections_feature_time ON inspections (feature, created_at);
CREATE INDEX inspections_time ON inspections (created_at);
