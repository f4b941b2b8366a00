-- The statistics ("the last measured inspection of each part of a feature in a window") group
-- by part over a feature's rows in a time range, reading the verdict and the part serial: with
-- them in the index the grouping never reads the table's rows (kilobytes each, with their
-- bodies). It replaces (feature, created_at), of which it is an extension.
CREATE INDEX inspections_stats ON inspections (feature, created_at, verdict, part_serial);
DROP INDEX inspections_feature_time;
