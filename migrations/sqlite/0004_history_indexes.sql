-- The history's filters walk their index in id order (newest first, keyset paging), so that a
-- page of 100 rows filtered by feature, part or cell reads about 100 rows, not every match
-- sorted: a feature filter on 100 000 rows took 1.3 s with only (feature, created_at).
CREATE INDEX inspections_feature_id ON inspections (feature, id);
CREATE INDEX inspections_part_id ON inspections (part_serial, id);
CREATE INDEX inspections_cell_id ON inspections (cell, id);
