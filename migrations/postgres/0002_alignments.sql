-- Part alignment (feature-plan/2), as in SQLite: alignments per part serial, and the
-- inspections of aligned features judged in the aligned part frame. Not partitioned: a few
-- rows per part, against the thousands of inspections.
CREATE TABLE alignments (
    id          bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    part        text NOT NULL,
    part_serial text NOT NULL,
    created_at  timestamptz NOT NULL,
    aligned     bigint NOT NULL,       -- 1: aligned; 0: a datum failed
    datum_ids   text NOT NULL,          -- the part definition's hash and the datum inspections it was computed from
    body_json   text NOT NULL           -- the alignment as the API shows it
);
CREATE INDEX alignments_serial ON alignments (part, part_serial, id);
-- One alignment per set of datum inspections (and part definition): two requests aligning the
-- same part serial at once store it once.
CREATE UNIQUE INDEX alignments_once ON alignments (part, part_serial, datum_ids);

CREATE TABLE aligned (
    inspection_id    bigint NOT NULL,
    alignment_id     bigint NOT NULL REFERENCES alignments (id),
    feature          text NOT NULL,
    part_serial      text NOT NULL,
    verdict          text NOT NULL,     -- pass or fail, in the aligned frame
    center_x_base_mm double precision NOT NULL,     -- the numbers of the inspection, its deviations aligned
    center_y_base_mm double precision NOT NULL,
    center_z_base_mm double precision NOT NULL,
    diameter_mm      double precision NOT NULL,
    dev_x_mm         double precision NOT NULL,
    dev_y_mm         double precision NOT NULL,
    dev_normal_mm    double precision NOT NULL,
    true_position_mm double precision NOT NULL,
    diameter_dev_mm  double precision NOT NULL,
    normal_dev_deg   double precision NOT NULL,
    body_json        text NOT NULL,     -- the aligned judgement as the API shows it
    PRIMARY KEY (inspection_id, alignment_id)
);
CREATE INDEX aligned_feature ON aligned (feature, inspection_id);
