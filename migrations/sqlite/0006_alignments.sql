-- Part alignment (feature-plan/2): per part serial, the placement of the part computed from
-- its datum inspections (or why it could not be: a datum refused), and per inspection of an
-- aligned feature its deviations judged in the aligned part frame. Both are kept, never
-- changed: a datum measured again makes a new alignment, and the newest row counts.
CREATE TABLE alignments (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    part        TEXT NOT NULL,
    part_serial TEXT NOT NULL,
    created_at  TEXT NOT NULL,          -- RFC 3339, UTC
    aligned     INTEGER NOT NULL,       -- 1: aligned; 0: a datum failed
    datum_ids   TEXT NOT NULL,          -- the part definition's hash and the datum inspections it was computed from
    body_json   TEXT NOT NULL           -- the alignment as the API shows it
);
CREATE INDEX alignments_serial ON alignments (part, part_serial, id);
-- One alignment per set of datum inspections (and part definition): two requests aligning the
-- same part serial at once store it once.
CREATE UNIQUE INDEX alignments_once ON alignments (part, part_serial, datum_ids);

CREATE TABLE aligned (
    inspection_id    INTEGER NOT NULL,
    alignment_id     INTEGER NOT NULL REFERENCES alignments (id),
    feature          TEXT NOT NULL,
    part_serial      TEXT NOT NULL,
    verdict          TEXT NOT NULL,     -- pass or fail, in the aligned frame
    center_x_base_mm REAL NOT NULL,     -- the numbers of the inspection, its deviations aligned
    center_y_base_mm REAL NOT NULL,
    center_z_base_mm REAL NOT NULL,
    diameter_mm      REAL NOT NULL,
    dev_x_mm         REAL NOT NULL,
    dev_y_mm         REAL NOT NULL,
    dev_normal_mm    REAL NOT NULL,
    true_position_mm REAL NOT NULL,
    diameter_dev_mm  REAL NOT NULL,
    normal_dev_deg   REAL NOT NULL,
    body_json        TEXT NOT NULL,     -- the aligned judgement as the API shows it
    PRIMARY KEY (inspection_id, alignment_id)
);
CREATE INDEX aligned_feature ON aligned (feature, inspection_id);
