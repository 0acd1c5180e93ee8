-- One store for any number of identical instances (issue 17): each record's sequence number in its
-- structure (arrival order), the structure's lease (epoch, owner, expiry on the database's clock) and
-- how far it is folded, a record's attempts, an estimate's publication mark, the store's identity.
ALTER TABLE structures ADD COLUMN config_version BIGINT NOT NULL DEFAULT 1;
ALTER TABLE structures ADD COLUMN next_seq BIGINT NOT NULL DEFAULT 0;
ALTER TABLE structures ADD COLUMN folded_seq BIGINT NOT NULL DEFAULT 0;
ALTER TABLE structures ADD COLUMN epoch BIGINT NOT NULL DEFAULT 0;
ALTER TABLE structures ADD COLUMN lease_owner TEXT;
ALTER TABLE structures ADD COLUMN lease_expires {float};
ALTER TABLE structures ADD COLUMN last_error TEXT;
ALTER TABLE records ADD COLUMN seq BIGINT;
ALTER TABLE records ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0;
ALTER TABLE estimates ADD COLUMN published INTEGER NOT NULL DEFAULT 1;
ALTER TABLE chunks ADD COLUMN box TEXT NOT NULL DEFAULT 'box';
ALTER TABLE chunks ADD COLUMN samples INTEGER NOT NULL DEFAULT 0;
CREATE UNIQUE INDEX records_by_seq ON records (structure, seq);
CREATE INDEX records_by_status ON records (structure, status);
CREATE INDEX estimates_unpublished ON estimates (structure, id) WHERE published = 0;
CREATE INDEX alerts_by_structure ON alerts (structure, id);
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
-- the records of an earlier database in their arrival order (received, then id); a gap has no number
UPDATE records SET seq = (SELECT COUNT(*) FROM records r WHERE r.structure = records.structure AND r.status <> 'gap'
    AND (r.received < records.received OR (r.received = records.received AND r.record_id <= records.record_id)))
    WHERE status <> 'gap';
UPDATE structures SET next_seq = (SELECT COALESCE(MAX(seq), 0) FROM records WHERE records.structure = structures.name);
UPDATE structures SET folded_seq = COALESCE((SELECT MIN(seq) - 1 FROM records
    WHERE records.structure = structures.name AND status = 'pending'), next_seq);
