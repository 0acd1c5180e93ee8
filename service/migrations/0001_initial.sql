-- The embedded store's schema before versioned migrations (the service of issues 4-11); a database
-- made by that service already holds these tables: IF NOT EXISTS leaves them as they are.
-- Tokens: {float} a double-precision column, {serial} an integer key the database numbers.
CREATE TABLE IF NOT EXISTS structures (name TEXT PRIMARY KEY, config TEXT NOT NULL, updated {float} NOT NULL);
CREATE TABLE IF NOT EXISTS records (
    structure TEXT NOT NULL, record_id TEXT NOT NULL, received {float} NOT NULL, digest TEXT NOT NULL,
    data TEXT NOT NULL, status TEXT NOT NULL, error TEXT, PRIMARY KEY (structure, record_id));
CREATE TABLE IF NOT EXISTS chunks (
    structure TEXT NOT NULL, record_id TEXT NOT NULL, idx INTEGER NOT NULL, count INTEGER NOT NULL,
    data TEXT NOT NULL, received {float} NOT NULL, PRIMARY KEY (structure, record_id, idx));
CREATE TABLE IF NOT EXISTS estimates (
    id {serial}, structure TEXT NOT NULL, created {float} NOT NULL, record_ids TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS alerts (
    id {serial}, structure TEXT NOT NULL, created {float} NOT NULL, data TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS estimates_by_structure ON estimates (structure, created);
CREATE TABLE IF NOT EXISTS posteriors (structure TEXT PRIMARY KEY, data TEXT NOT NULL, updated {float} NOT NULL);
