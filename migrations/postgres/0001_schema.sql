-- holesight's schema in PostgreSQL (one plant database, many cells, several instances).
-- Times are timestamptz; the service reads them back as RFC 3339 text in UTC.

-- Calibrations an inspection was measured with, stored once, by content hash.
CREATE TABLE calibrations (
    hash        text PRIMARY KEY,      -- sha256 of sensor_toml || 0x00 || urdf
    sensor_toml text NOT NULL,
    urdf        text NOT NULL,
    created_at  timestamptz NOT NULL
);

CREATE SEQUENCE inspections_id_seq AS bigint;

-- Every attempt a cell controller made: measured (pass / fail) or not (error), partitioned by
-- month of created_at (inspections_YYYY_MM, made ahead by the service).
CREATE TABLE inspections (
    id               bigint NOT NULL,
    cell             text NOT NULL,
    request_id       text NOT NULL,
    content_hash     text NOT NULL,    -- sha256 of both images and the meta JSON
    created_at       timestamptz NOT NULL,
    feature          text NOT NULL,
    part_serial      text,
    verdict          text NOT NULL CHECK (verdict IN ('pass', 'fail', 'error')),
    response_json    text NOT NULL,    -- the body answered, returned again on a retry
    meta_json        text NOT NULL,    -- the request's meta part, as it came
    calibration_hash text NOT NULL REFERENCES calibrations (hash),
    tolerances_json  text,
    method           text NOT NULL,
    software_version text NOT NULL,
    laser_sha256     text NOT NULL,
    led_sha256       text NOT NULL,
    -- Results, for filtering, statistics and CSV (NULL when not measured).
    center_x_base_mm double precision,
    center_y_base_mm double precision,
    center_z_base_mm double precision,
    diameter_mm      double precision,
    dev_x_mm         double precision,
    dev_y_mm         double precision,
    dev_normal_mm    double precision,
    true_position_mm double precision,
    diameter_dev_mm  double precision,
    normal_dev_deg   double precision,
    PRIMARY KEY (id, created_at)
) PARTITION BY RANGE (created_at);

-- What no month holds (a clock far off, a copy of old history before its months were made).
CREATE TABLE inspections_default PARTITION OF inspections DEFAULT;

-- The history's filters walk their index in id order (newest first, keyset paging). The
-- statistics read a feature's time range from their index alone: it includes every column they
-- read, since a feature's rows lie one per page among every other feature's (a week of one
-- feature on ten million rows was 14 000 random page reads, 6.6 s with a cold cache).
CREATE INDEX inspections_feature_id ON inspections (feature, id);
CREATE INDEX inspections_part_id ON inspections (part_serial, id);
CREATE INDEX inspections_cell_id ON inspections (cell, id);
CREATE INDEX inspections_verdict_id ON inspections (verdict, id);
-- "The fails of this feature", "the refusals of this cell": without the verdict in the key, a
-- feature that fails on every part (its rows one per page) made the planner fetch and sort all
-- of them (32 s with a cold cache on ten million rows).
CREATE INDEX inspections_feature_verdict_id ON inspections (feature, verdict, id);
CREATE INDEX inspections_cell_verdict_id ON inspections (cell, verdict, id);
CREATE INDEX inspections_time ON inspections (created_at);
CREATE INDEX inspections_stats ON inspections (feature, created_at, verdict, part_serial) INCLUDE (
    id, calibration_hash, software_version, center_x_base_mm, center_y_base_mm, center_z_base_mm, diameter_mm,
    dev_x_mm, dev_y_mm, dev_normal_mm, true_position_mm, diameter_dev_mm, normal_dev_deg
);

-- One request per (cell, request_id), across partitions and instances.
CREATE TABLE request_keys (
    cell          text NOT NULL,
    request_id    text NOT NULL,
    inspection_id bigint NOT NULL,
    created_at    timestamptz NOT NULL,
    PRIMARY KEY (cell, request_id)
);
CREATE INDEX request_keys_time ON request_keys (created_at);

-- Per cell its newest inspection (the overview), kept by every insert.
CREATE TABLE cells (
    cell    text PRIMARY KEY,
    last_id bigint NOT NULL
);

-- Frozen control limits of a feature (Phase II, ISO 7870-2), as in SQLite.
CREATE TABLE baselines (
    id            bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    feature       text NOT NULL,
    from_id       bigint,
    to_id         bigint,
    since         timestamptz,
    until         timestamptz,
    subgroup_size bigint NOT NULL,
    set_at        timestamptz NOT NULL,
    set_by        text NOT NULL,
    cleared_at    timestamptz
);
CREATE INDEX baselines_feature ON baselines (feature, id);

CREATE TABLE baseline_limits (
    baseline_id    bigint NOT NULL REFERENCES baselines (id),
    characteristic text NOT NULL,
    points         bigint NOT NULL,
    center         double precision NOT NULL,
    location_sigma double precision NOT NULL,
    location_lcl   double precision NOT NULL,
    location_ucl   double precision NOT NULL,
    spread_center  double precision NOT NULL,
    spread_lcl     double precision NOT NULL,
    spread_ucl     double precision NOT NULL,
    sigma_within   double precision NOT NULL,
    PRIMARY KEY (baseline_id, characteristic)
);

-- Images, content-addressed (sha256 of the bytes), partitioned by the day they were stored
-- (images_YYYYMMDD): the same bytes are one row a day, and retention drops whole days.
CREATE TABLE images (
    sha256 text NOT NULL,
    day    date NOT NULL,
    bytes  bytea NOT NULL,
    PRIMARY KEY (sha256, day)
) PARTITION BY RANGE (day);
CREATE TABLE images_default PARTITION OF images DEFAULT;

-- Makes the months [first_month, last_month] of inspections and the days [first_day,
-- last_day] of images that do not exist yet. Instances take turns on an advisory lock.
CREATE FUNCTION holesight_make_partitions(first_month date, last_month date, first_day date, last_day date)
RETURNS void LANGUAGE plpgsql AS $$
DECLARE
    m date := date_trunc('month', first_month)::date;
    d date := first_day;
    name text;
BEGIN
    PERFORM pg_advisory_xact_lock(hashtext('holesight partitions'));
    WHILE m <= last_month LOOP
        name := 'inspections_' || to_char(m, 'YYYY_MM');
        IF to_regclass(name) IS NULL THEN
            EXECUTE format('CREATE TABLE %I PARTITION OF inspections FOR VALUES FROM (%L) TO (%L)',
                name, m::timestamp AT TIME ZONE 'UTC', (m + interval '1 month')::timestamp AT TIME ZONE 'UTC');
        END IF;
        m := (m + interval '1 month')::date;
    END LOOP;
    WHILE d <= last_day LOOP
        name := 'images_' || to_char(d, 'YYYYMMDD');
        IF to_regclass(name) IS NULL THEN
            EXECUTE format('CREATE TABLE %I PARTITION OF images FOR VALUES FROM (%L) TO (%L)', name, d, d + 1);
        END IF;
        d := d + 1;
    END LOOP;
END $$;

-- The partitions the service made of a table, with the end of their range.
CREATE FUNCTION holesight_partitions(parent text)
RETURNS TABLE (name text, upper_bound timestamptz) LANGUAGE sql STABLE AS $$
    SELECT c.relname::text,
           CASE WHEN c.relname ~ '^inspections_[0-9]{4}_[0-9]{2}$'
                THEN (to_date(substr(c.relname, 13), 'YYYY_MM') + interval '1 month')::timestamp AT TIME ZONE 'UTC'
                ELSE (to_date(substr(c.relname, 8), 'YYYYMMDD') + 1)::timestamp AT TIME ZONE 'UTC'
           END
    FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid
    WHERE i.inhparent = parent::regclass
      AND (c.relname ~ '^inspections_[0-9]{4}_[0-9]{2}$' OR c.relname ~ '^images_[0-9]{8}$')
$$;
