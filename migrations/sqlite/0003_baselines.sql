-- Frozen control limits of a feature (Phase II, ISO 7870-2): the range of inspections they
-- were computed from and, per characteristic, the limits. A baseline is never changed: a new
-- one supersedes it (the newest row of a feature is the one in force), and clearing stamps
-- cleared_at on it.
CREATE TABLE baselines (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    feature       TEXT NOT NULL,
    from_id       INTEGER,              -- inspection ids, inclusive (NULL: open)
    to_id         INTEGER,
    since         TEXT,                 -- RFC 3339, UTC, inclusive (NULL: open)
    until         TEXT,                 -- exclusive
    subgroup_size INTEGER NOT NULL,
    set_at        TEXT NOT NULL,
    set_by        TEXT NOT NULL,
    cleared_at    TEXT
);

CREATE INDEX baselines_feature ON baselines (feature, id);

CREATE TABLE baseline_limits (
    baseline_id    INTEGER NOT NULL REFERENCES baselines (id),
    characteristic TEXT NOT NULL,       -- a CSV column name: dev_x_mm, true_position_mm, ...
    points         INTEGER NOT NULL,    -- parts the limits were computed from
    center         REAL NOT NULL,
    location_sigma REAL NOT NULL,       -- σ of a plotted point (σ / √n for subgroup means)
    location_lcl   REAL NOT NULL,
    location_ucl   REAL NOT NULL,
    spread_center  REAL NOT NULL,
    spread_lcl     REAL NOT NULL,
    spread_ucl     REAL NOT NULL,
    sigma_within   REAL NOT NULL,       -- σ of one value within subgroups (MR̄/d2, R̄/d2, S̄/c4)
    PRIMARY KEY (baseline_id, characteristic)
);
