-- The HTTP status answered is not stored: it follows from the verdict (error: 422, else 201),
-- and the store knows nothing of HTTP.
ALTER TABLE inspections DROP COLUMN http_status;
